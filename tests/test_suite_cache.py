"""The test suite's compile cache bound (tests/conftest.py): the least recently written files go first."""

import os

from tests.conftest import prune_cache


def _file(folder, name, size, mtime):
    path = folder / name
    path.write_bytes(b"x" * size)
    os.utime(path, (mtime, mtime))
    return path


def test_prune_keeps_the_newest_files_within_the_limit(tmp_path):
    old = _file(tmp_path, "old", 400, 1_000)
    middle = _file(tmp_path, "middle", 300, 2_000)
    new = _file(tmp_path, "new", 300, 3_000)
    (tmp_path / "sub").mkdir()  # folders are left alone
    prune_cache(tmp_path, 700)
    assert not old.exists() and middle.exists() and new.exists() and (tmp_path / "sub").is_dir()
    prune_cache(tmp_path, 299)
    assert not middle.exists() and not new.exists()


def test_prune_under_the_limit_deletes_nothing(tmp_path):
    files = [_file(tmp_path, f"f{i}", 100, 1_000 + i) for i in range(3)]
    prune_cache(tmp_path, 300)
    assert all(f.exists() for f in files)
