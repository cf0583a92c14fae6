# Two entry points: `make demo` (the main job: a sweep and its report) and `make test`.
# Each creates .venv and installs the package on first use; later runs reuse it.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check --upgrade pip
	$(PY) -m pip install -q --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

# The demo keeps its compiled programs in the CLI's default cache folder (~/.cache/mjxfall/jax), the tests in
# ~/.cache/mjxfall/jax-tests (tests/conftest.py): a later run on this machine, from any clone, loads them.
demo: $(STAMP)
	$(VENV)/bin/mjxfall scene sweeps/figure1_scene.toml --out out/figure1_scene.png
	$(VENV)/bin/mjxfall sweep sweeps/quick.toml --out out/quick
	$(VENV)/bin/mjxfall report out/quick --out out/quick_report

# Two workers, a test file each at a time (its module fixtures stay in one process); the
# compiled programs are shared between them, and with later runs, through the persistent compile cache.
test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile

bench: $(STAMP)
	$(PY) benchmarks/planner.py

clean:
	rm -rf $(VENV) out .cache
