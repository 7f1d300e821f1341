# Two commands: `make train` (the main job) and `make test`. Both create .venv on first use.
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
# Kernel cache inside the checkout so CI reuses it across its test processes in one run.
export WARP_CACHE_PATH ?= $(CURDIR)/.cache/warp
# torch pinned here: on a CPU-only machine this picks the local CPU build; on a GPU workstation the
# same pin resolves to the normal CUDA wheel.
TORCH   ?= torch==2.13.0
ARGS    ?=

.PHONY: setup train test lint

$(BIN)/.installed: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q "$(TORCH)"
	$(BIN)/pip install -q -e ".[dev]"
	touch $@

setup: $(BIN)/.installed

train: setup
	$(BIN)/python train.py $(ARGS)

test: setup
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -n 2 --dist loadfile $(ARGS)

lint: setup
	$(BIN)/ruff check . && $(BIN)/ruff format --check .
