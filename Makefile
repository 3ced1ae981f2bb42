# Quick start: `make run` (set-up, then the main job) and `make test` (set-up, then the suite).
# The venv is made once and the project installed into it; torch is installed only when the
# venv has none, so a GPU user who put their own CUDA build in .venv keeps it.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# The CPU build that lies on disk on our machines; an unpinned torch would pull a CUDA build.
TORCH_SPEC ?= torch==2.13.0

.PHONY: setup run test test-fast bench clean-cache

$(PY):
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q "$(TORCH_SPEC)"
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

setup: $(STAMP)

run: setup
	$(PY) -m simlidar.motion preview walk --out results/preview/walk.gif
	$(PY) -m simlidar.motion preview walk --out results/preview/walk.png

test: setup
	$(PY) -m pytest -q

test-fast: setup
	$(PY) -m pytest -q -m "not slow"

bench: setup
	$(PY) benchmarks/body_bench.py
