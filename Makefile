# Two entry points: `make demo` (the main job on the bundled scene) and `make test`.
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

demo: $(STAMP)
	$(VENV)/bin/mjxfall scene sweeps/figure1_scene.toml --out out/figure1_scene.png
	$(VENV)/bin/mjxfall plan --scene sweeps/figure1_scene.toml --direction 0 --force 450 --out out/plan_forward_450N.png

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) benchmarks/planner.py

clean:
	rm -rf $(VENV) out .cache
