# apest: `make demo` and `make test` work on a fresh clone (they create .venv).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint typecheck unit vm bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/apest demo --out out/demo

lint: $(STAMP)
	$(BIN)/ruff check apest tests bench
	$(BIN)/ruff format --check apest tests bench

typecheck: $(STAMP)
	$(BIN)/mypy

unit: $(STAMP)
	$(BIN)/pytest -q --doctest-modules apest tests

test: lint typecheck unit

vm: $(STAMP)
	tests/vm/install-deps.sh
	$(BIN)/pytest -q tests/vm

bench: $(STAMP)
	$(BIN)/python bench/core_tick.py
	$(BIN)/python bench/replay_speed.py
	$(BIN)/python bench/fit_speed.py
	$(BIN)/python bench/daemon_load.py --duration 30
	$(BIN)/python bench/observer_lag.py

clean:
	rm -rf $(VENV) out .mypy_cache .ruff_cache .pytest_cache
