# The two commands of the README:
#   make sim    a full avoidance flight in the built-in simulator (MCAP log + plot in runs/demo)
#   make test   lint, types and the whole test suite
# Both create .venv from the pinned constraints on first use.

PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
WORLD ?= l-shape
SEED ?= 0
OUT ?= runs/demo

.PHONY: sim test lint bench venv clean

# The first install downloads about 1.3 GB of wheels (OpenCV, numba/LLVM, MAVSDK, Dask,
# matplotlib ...): a few minutes on a good line. pip prints each package as it goes; each step
# says first what it does.
$(STAMP): pyproject.toml constraints.txt
	@echo "== [1/4] creating $(VENV) with $(PYTHON) (first run only; then it is reused)"
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade "pip==25.3"
	@echo "== [2/4] installing ofpilot and its pinned dependencies: about 1.3 GB, 3-5 minutes"
	$(BIN)/python -m pip install --progress-bar on -c constraints.txt -e ".[dev,cluster]"
	@echo "== [3/4] installing the optional motioncapture library (compiled; may fail harmlessly)"
	$(BIN)/python -m pip install --progress-bar on -c constraints.txt -e ".[mocap]" \
		|| echo "motioncapture did not install: pose.source = 'motioncapture' is unavailable"
	@echo "== [4/4] compiling the Horn-Schunck kernels with numba (once, cached: 10-20 s)"
	$(BIN)/python -m ofpilot.warmup
	touch $(STAMP)
	@echo "== $(VENV) ready"

venv: $(STAMP)

sim: $(STAMP)
	$(BIN)/ofpilot sim run --world $(WORLD) --seed $(SEED) --out $(OUT)

lint: $(STAMP)
	$(BIN)/ruff check ofpilot tests
	$(BIN)/mypy

test: lint
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/ofpilot bench flow

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
