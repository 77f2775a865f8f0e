# Quickstart: `make demo` (set up + quick IK run: what CNT is for), `make test` (set up + lint + types
# + API docs + tests).  A light install of the library alone: pip install -c constraints.txt .
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# the public API whose docstrings make the reference (docs/api/, not tracked)
API := cntrain cntrain.core cntrain.tasks.base

.PHONY: setup demo test test-slow lint docs bench clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/cntrain reproduce ik --budget quick --out runs/ik-quick --overwrite

lint: $(STAMP)
	$(BIN)/ruff check src tests examples
	$(BIN)/mypy src

docs: $(STAMP)
	rm -rf docs/api
	$(BIN)/pdoc --output-directory docs/api $(API)

test: lint docs
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

bench: $(STAMP)
	$(BIN)/cntrain bench step

clean:
	rm -rf $(VENV) runs docs/api .pytest_cache .mypy_cache .ruff_cache
