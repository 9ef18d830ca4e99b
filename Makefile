# Two jobs on a fresh machine: `make demo` (the main job) and `make test` (the whole suite).
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
export VISLOC_DATA ?= $(abspath ../shared/data)

.PHONY: install demo test lint bench clean

$(BIN)/visloc: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[test]"
	touch $@

install: $(BIN)/visloc

## Build ie-tower and 7-Scenes maps in out/demo.db (SQLite), locate held-out queries, write out/demo/report.html
demo: install
	$(BIN)/visloc demo --db out/demo.db --report out/demo

## Install (chromium too), start a throw-away PostgreSQL on loopback, lint, run every test,
## stop the PostgreSQL server again (pass or fail)
test: install
	$(BIN)/ruff check src tests bench scripts
	$(BIN)/mypy
	scripts/chromium.sh
	url="$$(scripts/postgres.sh start)" && trap 'scripts/postgres.sh stop' EXIT && \
		VISLOC_TEST_POSTGRES_URL="$$url" $(BIN)/python -m pytest -ra

lint: install
	$(BIN)/ruff check src tests bench scripts
	$(BIN)/ruff format --check src tests bench
	$(BIN)/mypy

bench: install
	$(BIN)/pip install --quiet -e ".[test,bench]"
	cd bench && ../$(BIN)/python matching.py && ../$(BIN)/python scaling.py

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
