# Two entry points (README): `make demo` and `make test`; each creates .venv if needed.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test docs clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/granflow run experiments/annular.toml --profile quick

test: $(STAMP)
	$(BIN)/python -m pytest -q --durations=15

docs: $(STAMP)
	$(BIN)/python tools/gen_spec_docs.py

clean:
	rm -rf runs .pytest_cache
