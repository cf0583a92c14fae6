"""`mjxfall scene` end to end: the bundled scene, bad scene files, and the README's kernel example."""

import json
import pathlib
import re
import subprocess
import sys

import jax
import numpy as np
import pytest

from mjxfall.cli import main
from tests.reference import chosen_candidate

ROOT = pathlib.Path(__file__).resolve().parent.parent
BUNDLED = ROOT / "sweeps" / "figure1_scene.toml"

GOOD_OBJECT = "[[scene.objects]]\nx = 1.5\ny = 0.0\nradius = 0.3\n"


def test_bundled_scene_prints_regions_and_draws_a_png(tmp_path, capsys):
    out = tmp_path / "scene.png"
    assert main(["scene", str(BUNDLED), "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["scene"] == "figure1" and len(report["regions"]) == 4
    widths = [r["width_deg"] for r in report["regions"]]
    assert all(0 < w < 360 for w in widths)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert list(tmp_path.iterdir()) == [out]  # no temp file left


@pytest.mark.parametrize(
    "body, field",
    [
        ("[scene]\n[[scene.objects]]\nx = 1.5\ny = 0.0\nradius = -0.2\n", r"scene\.objects\[0\]\.radius"),
        ("[scene]\n" + GOOD_OBJECT + "[[scene.objects]]\nx = 0.2\ny = 0.1\nradius = 0.2\n", r"scene\.objects\[1\].*footprint"),
        ("[scene]\n[[scene.objects]]\nx = nan\ny = 0.0\nradius = 0.2\n", r"scene\.objects\[0\]\.x.*finite"),
        ("[scene]\n[[scene.objects]]\ny = 2.0\nradius = 0.2\n", r"scene\.objects\[0\]\.x: Field required"),
        ("[scene]\nreach_factor = 'far'\n", r"scene\.reach_factor"),
        ("[scene]\ncolour = 'red'\n", r"scene\.colour: unknown field"),
        ("[robot]\nradius = 0.3\n", r"scene: Field required"),
        ("[scene\n", r"not valid TOML"),
    ],
)
def test_bad_scene_files_give_one_line_and_no_output(tmp_path, capsys, body, field):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    out = tmp_path / "out" / "scene.png"
    assert main(["scene", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err
    assert err.startswith(f"error: {path}: ")
    assert re.search(field, err), err
    assert not out.exists() and not out.parent.exists()


def test_missing_file_and_bad_arguments(tmp_path, capsys):
    assert main(["scene", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "a.png")]) == 2
    assert "nope.toml: no such file" in capsys.readouterr().err
    assert main(["scene", str(BUNDLED), "--w1", "heavy"]) == 2
    assert "--w1" in capsys.readouterr().err
    assert main(["scene", str(BUNDLED), "--out", str(tmp_path / "a.jpg")]) == 2
    assert "--out" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_console_script_exit_code():
    proc = subprocess.run(
        [sys.executable, "-m", "mjxfall.cli", "scene", "missing.toml"], capture_output=True, text=True, cwd=ROOT
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == "error: missing.toml: no such file"


def test_readme_planner_example_runs_and_is_right():
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
    example = next(b for b in blocks if "plan_push" in b)
    namespace: dict = {}
    exec(compile(example, "README.md", "exec"), namespace)
    plans = namespace["plans"]
    assert plans.plan.strategy.shape == (12,)
    assert bool(np.all(np.asarray(plans.trigger.falls)))
    # Every row's choice is the decision rule (DESIGN 3.6) applied to its own candidates, in NumPy
    # (the batched kernel against one push at a time is tests/test_planner.py's).
    plan = jax.tree.map(np.asarray, plans.plan)
    for row in range(12):
        expect = chosen_candidate(plan.candidates.score[row], bool(plan.steady[row]), bool(plan.unavoidable[row]))
        assert int(plan.chosen[row]) == expect, row
        assert int(plan.strategy[row]) == int(plan.candidates.strategy[row, expect])


def test_readme_kernel_example_runs_and_is_right():
    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", readme, flags=re.S)
    assert blocks, "README has no python example"
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    best, n_regions = np.asarray(namespace["best"]), np.asarray(namespace["n_regions"])
    assert best.shape == (64,) and n_regions.shape == (64,)
    # The example's answer is the minimum of the score over its directions, scene by scene.
    import mjxfall

    objects, theta = namespace["objects"], namespace["theta"]
    for i in range(0, 64, 9):
        regions = mjxfall.safe_fall_regions(objects[i], 0.3, 1.3)
        scores = np.asarray(mjxfall.score_directions(theta, regions))
        assert scores[np.argmin(scores)] == pytest.approx(
            float(mjxfall.score_directions(best[i], regions)), abs=1e-6
        )
        assert int(n_regions[i]) == int(regions.count)
