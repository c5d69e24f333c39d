# Two entry points (README): `make demo` and `make test`; each creates .venv if needed.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast docs clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# the demo replaces its own earlier run (runs/annular-quick); any other run folder is refused
# without --resume or --overwrite
demo: $(STAMP)
	$(BIN)/granflow run experiments/annular.toml --profile quick --overwrite

# two pytest-xdist workers (CI has two cores); a file's tests stay on one worker, so that a
# module's expensive fixture (a reduced-size run) is computed once
TEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=25

# the unit tier: every test but those marked slow (DEM runs of noticeable cost, `granflow run`s,
# LAMMPS; tests/conftest.py says which and why); `make test` stays the whole suite
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=25 -m "not slow"

docs: $(STAMP)
	$(BIN)/python tools/gen_spec_docs.py

clean:
	rm -rf runs .pytest_cache
