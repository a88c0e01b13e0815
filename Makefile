# Two entry points for users: `make demo` and `make test`. Both create .venv with the pinned stack
# when it is missing (or when pyproject.toml / constraints.txt changed).
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= outputs/demo
STAMP := $(VENV)/.installed

.PHONY: demo test test-all lint format venv clean urdf lab clean-notebooks

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	bash scripts/bootstrap.sh "$(PYTHON)" "$(VENV)"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/poppy-ctrl demo --out $(OUT)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

# The suite on every core (pytest-xdist; `-n auto` is one worker per core plus one, tests/conftest.py: the suite
# waits ~40 % of its time); tests marked `minutes` (full-size benchmarks) only in test-all.
PYTEST_XDIST ?= -n auto --dist loadgroup

test: lint
	$(PY) -m poppy_ctrl.model.urdf_gen --check
	$(PY) -m pytest $(PYTEST_XDIST)

test-all: lint
	$(PY) -m poppy_ctrl.model.urdf_gen --check
	$(PY) -m pytest $(PYTEST_XDIST) -m ""

urdf: $(STAMP)
	$(PY) -m poppy_ctrl.model.urdf_gen

# JupyterLab on the experiment notebooks (installs the `notebooks` extra on first use).
lab: $(STAMP)
	$(PY) -m pip install -q -c constraints.txt -e ".[notebooks]"
	$(PY) -m jupyter lab notebooks/

# Notebooks are committed without outputs (tests/test_notebooks.py checks it).
clean-notebooks: $(STAMP)
	$(PY) scripts/clear_notebooks.py notebooks/*.ipynb

clean:
	rm -rf $(VENV) outputs .pytest_cache .ruff_cache
