# tractionlab: the two commands of the README are `make reproduce` and `make test`.
# Each sets up a virtual environment in .venv (once per change of pyproject.toml) and runs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= results
STAMP := $(VENV)/.installed

.PHONY: setup reproduce test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[test,bench]"
	touch $(STAMP)

setup: $(STAMP)

reproduce: $(STAMP)
	MPLBACKEND=Agg $(BIN)/tractionlab reproduce --out $(OUT)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks

test: $(STAMP) lint
	MPLBACKEND=Agg $(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py

clean:
	rm -rf $(VENV) build src/*.egg-info .pytest_cache .ruff_cache
