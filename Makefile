# ehas — the two commands a new user needs: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test bench lint mutation clean docs

$(BIN)/ehas: pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(BIN)/ehas

$(VENV): $(BIN)/ehas

demo: $(VENV)
	$(BIN)/ehas compare --out ehas-out/compare

# The suite runs on every core (pytest-xdist): -n auto is one worker per core, fewer when
# memory is short; --dist loadgroup keeps the tests of a module fixture on one worker and
# hands the longest tests out first (tests/conftest.py).  Serially:
#   make test PYTEST_ARGS="-n 0"
# and pytest's own options go there too, e.g. PYTEST_ARGS="-n 2 --durations=25".
PYTEST_ARGS ?= -n auto --dist loadgroup
test: $(VENV)
	$(BIN)/ruff check .
	$(BIN)/python tools/lint_imports.py
	MPLBACKEND=Agg EHAS_NO_PLOTS=1 $(BIN)/python -m pytest -q $(PYTEST_ARGS)

bench: $(VENV)
	@for f in benchmarks/bench_*.py; do echo "== $$f" >&2; MPLBACKEND=Agg $(BIN)/python $$f || exit 1; done

# Mutation testing (mutmut >= 3), one module at a time with the tests that cover it; slow
# (minutes per module on 2 cores), not part of `make test`.  Scores: docs/testing/mutation.md.
# MUTATION_MODULES="metrics rmpc-gains" picks modules (python tools/mutation.py --list).
MUTATION_MODULES ?=
mutation: $(VENV)
	$(BIN)/python -m pip install --quiet -e '.[mutation]'
	MPLBACKEND=Agg EHAS_NO_PLOTS=1 $(BIN)/python tools/mutation.py $(MUTATION_MODULES)

# the documentation site, strict (a warning fails): notebooks executed once into
# build/notebooks/ (the notebook tests write the same copies), then mkdocs from build/ (so the
# API collector finds the staged package layout, not the ehas/ folder of the checkout)
docs: $(VENV)
	@$(BIN)/python -c "import mkdocs, material, mkdocstrings, mkdocs_jupyter" 2>/dev/null \
		|| $(BIN)/python -m pip install --quiet -e '.[docs]'
	MPLBACKEND=Agg nice $(BIN)/python tools/execute_notebooks.py
	mkdir -p build && cd build && NO_MKDOCS_2_WARNING=1 nice ../$(BIN)/mkdocs build --strict \
		-f ../mkdocs.yml
	@echo "site: build/site/index.html"

lint: $(VENV)
	$(BIN)/ruff check .
	$(BIN)/python tools/lint_imports.py

clean:
	rm -rf $(VENV) ehas-out .pytest_cache .ruff_cache
