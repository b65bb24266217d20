# Two entry points (see README "Quick start"): `make demo` and `make test`.
# Each creates .venv on first use and installs torch==2.13.0 explicitly before the project,
# so that pip never resolves a bare `torch` (which would pull a multi-GB CUDA build).
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.mlprl-installed

.PHONY: demo test lint bench setup clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet "torch==2.13.0"
	$(BIN)/python -m pip install --quiet -e ".[dev,bench,ray]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/mlprl demo

test: $(STAMP)
	$(BIN)/ruff check src tests examples
	$(BIN)/python -m pytest -q -n auto --maxprocesses=2

bench: $(STAMP)
	$(BIN)/mlprl bench lbm
	$(BIN)/mlprl bench sac

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info
