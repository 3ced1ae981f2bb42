# Quick start: `make run` (set-up, then the main job) and `make test` (set-up, then the suite).
# The venv is made once and the project installed into it; torch is installed only when the
# venv has none, so a GPU user who put their own CUDA build in .venv keeps it.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# The CPU build that lies on disk on our machines; an unpinned torch would pull a CUDA build.
TORCH_SPEC ?= torch==2.13.0

# glibc gives allocations over its mmap threshold (32 MB at most by default) back to the system on
# free, so each CPU training step faulted its activations in again: a fifth of a step was system
# time. Served from the heap and never trimmed, they stay (studies/benchmark.py sets the same).
export MALLOC_MMAP_THRESHOLD_ ?= 4294967296
export MALLOC_TRIM_THRESHOLD_ ?= 4294967296

.PHONY: setup run test test-fast bench study-repr

$(PY):
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(PY)
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q "$(TORCH_SPEC)"
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

setup: $(STAMP)

# The main job: a labelled training set of the street scene, then a look at it.
run: setup
	$(PY) -m simlidar.generate --scene street --workers 2 --overwrite
	$(PY) -m simlidar.preview data/street --sequence 0 --out results/preview/street_seq0.png
	$(PY) -m simlidar.motion preview walk --out results/preview/walk.png
	@echo "To look at sequence 0 in 3-D over time: $(PY) -m pip install -e '.[viewer]', then"
	@echo "  $(PY) -m simlidar.view data/street --sequence 0          (or --save seq0.rrd, or --web)"

test: setup
	$(PY) -m pytest -q

test-fast: setup
	$(PY) -m pytest -q -m "not slow"

bench: setup
	$(PY) benchmarks/body_bench.py
	$(PY) benchmarks/raycast_bench.py
	$(PY) benchmarks/effects_bench.py
	$(PY) benchmarks/generate_bench.py
	$(PY) benchmarks/bezier_bench.py
	$(PY) benchmarks/model_bench.py
	$(PY) benchmarks/rotations_bench.py
	$(PY) benchmarks/pointcloud_io_bench.py

# The paper's Fig. 2 on the procedural motions (add ARGS="--amass DIR" for AMASS files).
study-repr: setup
	$(PY) -m studies.representation_error --quick $(ARGS)
