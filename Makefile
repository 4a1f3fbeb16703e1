# tractionlab: the two commands of the README are `make reproduce` and `make test`.
# Each sets up a virtual environment in .venv (once per change of pyproject.toml) and runs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= results
STAMP := $(VENV)/.installed

.PHONY: setup reproduce test lint bench figures mutation clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[test,bench]"
	touch $(STAMP)

setup: $(STAMP)

reproduce: $(STAMP)
	MPLBACKEND=Agg $(BIN)/tractionlab reproduce --out $(OUT)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks docs/figures

test: $(STAMP) lint
	MPLBACKEND=Agg OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q

# Regenerate the README's figures (when the model or the defaults change).
figures: $(STAMP)
	MPLBACKEND=Agg $(BIN)/tractionlab demo --out docs/figures
	MPLBACKEND=Agg $(BIN)/tractionlab reproduce --out docs/figures/paper
	rm -f docs/figures/model.svg docs/figures/paper/*.svg
	MPLBACKEND=Agg $(BIN)/python docs/figures/make_traction_figures.py

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py

# Mutation testing of the force path ([tool.mutmut] in pyproject.toml; slow, not in CI).
# MUTANTS restricts the run, e.g. make mutation MUTANTS='tractionlab.control.safety*'.
MUTANTS ?=
mutation: $(STAMP)
	$(BIN)/pip install --quiet "mutmut>=3.3,<4"
	MPLBACKEND=Agg OPENBLAS_NUM_THREADS=1 $(BIN)/mutmut run --max-children 2 $(MUTANTS)
	$(BIN)/mutmut results

clean:
	rm -rf $(VENV) build src/*.egg-info .pytest_cache .ruff_cache
