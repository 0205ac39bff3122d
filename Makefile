# The two quick-start commands (see README.md): `make demo` and `make test`.
# Both bootstrap a virtual environment in .venv on first use; later runs only
# reinstall when pyproject.toml changes.

PYTHON ?= python3.11
VENV ?= .venv
# torch is installed first and on its own: a plain `pip install torch` on Linux
# pulls a multi-GB CUDA build. The default spec takes the CPU build where one is
# provided locally; override it for your machine, e.g.
#   make test TORCH_SPEC="torch==2.13.0+cpu" TORCH_INDEX_URL=<your CPU wheel index>
TORCH_SPEC ?= torch==2.13.0
TORCH_INDEX_URL ?=
EXTRAS ?= all

BIN := $(VENV)/bin
STAMP := $(VENV)/.handtool-installed
TORCH_INDEX_OPT := $(if $(TORCH_INDEX_URL),--extra-index-url $(TORCH_INDEX_URL),)

.PHONY: demo test lint format bench docs clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet $(TORCH_INDEX_OPT) "$(TORCH_SPEC)"
	$(BIN)/python -m pip install --quiet $(TORCH_INDEX_OPT) -e ".[$(EXTRAS)]" "$(TORCH_SPEC)"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/handtool demo --overwrite  # out/demo/ is the target's own folder

test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples docs
	$(BIN)/ruff format --check src tests benchmarks examples docs
	$(BIN)/mypy
	$(BIN)/python -m pytest
	$(BIN)/python -m sphinx -W --keep-going -E -q -b html docs docs/_build/html

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples docs
	$(BIN)/ruff format --check src tests benchmarks examples docs
	$(BIN)/mypy

format: $(STAMP)
	$(BIN)/ruff check --fix src tests benchmarks examples docs
	$(BIN)/ruff format src tests benchmarks examples docs

docs: $(STAMP)
	$(BIN)/python -m sphinx -W --keep-going -E -q -b html docs docs/_build/html

bench: $(STAMP)
	$(BIN)/python -m benchmarks

clean:
	rm -rf $(VENV) build dist src/*.egg-info .pytest_cache .ruff_cache
