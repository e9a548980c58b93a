# The two commands of the README: `make demo` (set up + run the main job) and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# On a CPU-only machine the CPU wheel is the small, fast one; on a GPU machine use e.g.
# `make setup TORCH=torch` to get the CUDA build that pip resolves for your platform.
TORCH ?= torch==2.13.0
# `make setup` refuses to start below this much free disk (a full disk fails pip halfway, as CI once did).
SETUP_FREE_GIB ?= 5

.PHONY: setup demo demo-quick test lint bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	@$(PYTHON) -c "import shutil, sys; free = shutil.disk_usage('.').free / 2**30; \
	sys.exit(None if free >= $(SETUP_FREE_GIB) else f'make setup: {free:.1f} GiB free on this disk; the virtual environment takes about 4 GiB and pip needs room for its downloads: free at least $(SETUP_FREE_GIB) GiB and rerun')"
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
