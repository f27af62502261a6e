# ehas — the two commands a new user needs: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test bench lint mutation clean

$(BIN)/ehas: pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(BIN)/ehas

$(VENV): $(BIN)/ehas

demo: $(VENV)
	$(BIN)/ehas compare --out ehas-out/compare

test: $(VENV)
	$(BIN)/ruff check .
	$(BIN)/python tools/lint_imports.py
	MPLBACKEND=Agg EHAS_NO_PLOTS=1 $(BIN)/python -m pytest -q

bench: $(VENV)
	@for f in benchmarks/bench_*.py; do echo "== $$f" >&2; MPLBACKEND=Agg $(BIN)/python $$f || exit 1; done

# Mutation testing (mutmut >= 3), one module at a time with the tests that cover it; slow
# (minutes per module on 2 cores), not part of `make test`.  Scores: docs/testing/mutation.md.
# MUTATION_MODULES="metrics rmpc-gains" picks modules (python tools/mutation.py --list).
MUTATION_MODULES ?=
mutation: $(VENV)
	$(BIN)/python -m pip install --quiet -e '.[mutation]'
	MPLBACKEND=Agg EHAS_NO_PLOTS=1 $(BIN)/python tools/mutation.py $(MUTATION_MODULES)

lint: $(VENV)
	$(BIN)/ruff check .
	$(BIN)/python tools/lint_imports.py

clean:
	rm -rf $(VENV) ehas-out .pytest_cache .ruff_cache
