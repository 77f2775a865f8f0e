# Quickstart: `make demo` (set up + Griewank quick run), `make test` (set up + lint + types + tests).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup demo test test-slow lint bench clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/cntrain reproduce griewank --budget quick --out runs/griewank-quick --overwrite

lint: $(STAMP)
	$(BIN)/ruff check src tests examples
	$(BIN)/mypy src

test: lint
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

bench: $(STAMP)
	$(BIN)/cntrain bench step

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
