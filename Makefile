# The two commands of the README: `make demo` (set up + run the main job) and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# On a CPU-only machine the CPU wheel is the small, fast one; on a GPU machine use e.g.
# `make setup TORCH=torch` to get the CUDA build that pip resolves for your platform.
TORCH ?= torch==2.13.0

.PHONY: setup demo demo-quick test lint bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install "$(TORCH)"
	$(PY) -m pip install -e ".[all,dev]"
	touch $@

demo: setup
	$(VENV)/bin/contactflow demo --out runs/demo

demo-quick: setup
	$(VENV)/bin/contactflow demo --quick --out runs/demo-quick

test: setup
	$(PY) -m pytest -q -n 2

lint: setup
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/lint-imports

bench: setup
	$(PY) -m benchmarks

clean:
	rm -rf $(VENV) runs .pytest_cache
