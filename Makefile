# tractionlab: the two commands of the README are `make reproduce` and `make test`.
# Each sets up a virtual environment in .venv (once per change of pyproject.toml) and runs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= results
STAMP := $(VENV)/.installed

.PHONY: setup reproduce test lint bench figures clean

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

clean:
	rm -rf $(VENV) build src/*.egg-info .pytest_cache .ruff_cache

# Build the documentation into docs/_build/html: first the pages' examples as doctests (a
# documented output that differs from the code's fails), then the HTML with warnings as errors,
# executing the gallery's scripts once (both builds share one environment in docs/_build/doctrees).
DOCS_STAMP := $(VENV)/.docs-installed
.PHONY: docs
$(DOCS_STAMP): pyproject.toml $(STAMP)
	$(BIN)/pip install --quiet -e ".[docs]"
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	MPLBACKEND=Agg OPENBLAS_NUM_THREADS=1 $(BIN)/sphinx-build -b doctest -W --keep-going -q -d docs/_build/doctrees docs docs/_build/doctest
	MPLBACKEND=Agg OPENBLAS_NUM_THREADS=1 $(BIN)/sphinx-build -b html -W --keep-going -q -d docs/_build/doctrees docs docs/_build/html
	@echo "docs: open docs/_build/html/index.html"
