# tractionlab: the two commands of the README are `make reproduce` and `make test`.
# Both set up a virtual environment in .venv (again after a change of pyproject.toml) and run.
# `make reproduce` needs the core install only; `make test` installs every extra (each capability's
# dependencies live in an extra of pyproject.toml) and Debian's PostgreSQL for the record store's tests.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= results
EXTRAS := test,bench,clinic,docs,sweep,mujoco,device,ui
CORE := $(VENV)/.installed-core
ALL := $(VENV)/.installed-all

.PHONY: setup reproduce test lint typecheck bench figures mutation clean

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

$(CORE): pyproject.toml | $(VENV)/bin/python
	$(BIN)/pip install --quiet -e .
	touch $(CORE)

$(ALL): pyproject.toml | $(VENV)/bin/python
	$(BIN)/pip install --quiet -e ".[$(EXTRAS)]"
	touch $(ALL) $(CORE)

setup: $(ALL)

reproduce: $(CORE)
	MPLBACKEND=Agg $(BIN)/tractionlab reproduce --out $(OUT)

lint: $(ALL)
	$(BIN)/ruff check src tests benchmarks docs/figures

typecheck: $(ALL)
	$(BIN)/mypy

test: $(ALL) lint typecheck
	MPLBACKEND=Agg OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q

# Regenerate the README's figures (when the model or the defaults change).
figures: $(ALL)
	MPLBACKEND=Agg $(BIN)/tractionlab demo --out docs/figures
	MPLBACKEND=Agg $(BIN)/tractionlab reproduce --out docs/figures/paper
	rm -f docs/figures/model.svg docs/figures/paper/*.svg
	MPLBACKEND=Agg $(BIN)/python docs/figures/make_traction_figures.py

bench: $(ALL)
	$(BIN)/python benchmarks/run.py

# Mutation testing of the force path ([tool.mutmut] in pyproject.toml; slow, not in CI).
# MUTANTS restricts the run, e.g. make mutation MUTANTS='tractionlab.control.safety*'.
MUTANTS ?=
mutation: $(ALL)
	$(BIN)/pip install --quiet "mutmut>=3.3,<4"
	MPLBACKEND=Agg OPENBLAS_NUM_THREADS=1 $(BIN)/mutmut run --max-children 2 $(MUTANTS)
	$(BIN)/mutmut results

clean:
	rm -rf $(VENV) build src/*.egg-info .pytest_cache .ruff_cache

# Build the documentation into docs/_build/html: first the pages' examples as doctests (a
# documented output that differs from the code's fails), then the HTML with warnings as errors,
# executing the gallery's scripts once (both builds share one environment in docs/_build/doctrees).
.PHONY: docs
docs: $(ALL)
	rm -rf docs/api/generated  # autosummary's pages of names that moved or went would warn
	MPLBACKEND=Agg OPENBLAS_NUM_THREADS=1 $(BIN)/sphinx-build -b doctest -W --keep-going -q -d docs/_build/doctrees docs docs/_build/doctest
	MPLBACKEND=Agg OPENBLAS_NUM_THREADS=1 $(BIN)/sphinx-build -b html -W --keep-going -q -d docs/_build/doctrees docs docs/_build/html
	@echo "docs: open docs/_build/html/index.html"

# The sweep's benchmark (issue 15): overhead over run_batch, memory per worker, scaling; QUICK=1 for --quick.
.PHONY: bench-sweep
bench-sweep: $(ALL)
	MPLBACKEND=Agg $(BIN)/python benchmarks/sweep.py $(if $(QUICK),--quick)
