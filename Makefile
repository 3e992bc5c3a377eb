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

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade "pip==25.3"
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev,cluster]"
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[mocap]" \
		|| echo "motioncapture did not install: pose.source = 'motioncapture' is unavailable"
	touch $(STAMP)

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
