# Two commands on a fresh machine: `make run` (the main job on the bundled defaults) and `make test`.
# Each creates the virtualenv and installs onmodel into it on first use.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
# One BLAS/OpenMP thread per process: numpy, torch and GPy fight over the cores otherwise.
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1
export MKL_NUM_THREADS ?= 1

.PHONY: run test test-loaded bench lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@

run: $(STAMP)
	$(BIN)/onmodel up $(ARGS)

test: $(STAMP)
	$(BIN)/python -m pytest $(ARGS)

# The suite with both cores kept busy by CPU burners: tests must hold on a loaded machine, not only an idle one.
test-loaded: $(STAMP)
	$(BIN)/python scripts/under_load.py -- $(BIN)/python -m pytest $(ARGS)

bench: $(STAMP)
	for b in benchmarks/[!_]*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy onmodel projector daemon drivers viewer refine

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
