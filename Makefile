# apest: `make demo` and `make test` work on a fresh clone.
#
# Everything is installed from the committed lock file, uv.lock, so every machine
# gets the same versions (`.ci/run` prints their hash). uv itself comes from
# requirements/uv.txt, pinned with hashes, into .tools/. `make lock` refreshes the
# lock on purpose; `make test-latest` tries the newest releases pyproject.toml allows.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
TOOLS := .tools
UV := $(TOOLS)/bin/uv
STAMP := $(VENV)/.installed
# uv never downloads a Python of its own: it uses $(PYTHON).
export UV_PYTHON_DOWNLOADS := never
export UV_PYTHON := $(PYTHON)
# compile the installed packages' bytecode once, at install, not at every first import
export UV_COMPILE_BYTECODE := 1
# the tests that build apest's wheel find uv here
export APEST_UV := $(abspath $(UV))

.PHONY: demo test check lint typecheck unit vm bench lock test-latest freeze clean mutants mutation bundle

$(UV): requirements/uv.txt
	test -x $(TOOLS)/bin/python || $(PYTHON) -m venv $(TOOLS)
	$(TOOLS)/bin/python -m pip install -q --require-hashes --no-deps -r requirements/uv.txt
	touch $(UV)

$(STAMP): $(UV) pyproject.toml uv.lock
	$(UV) sync -q --locked --all-extras
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/apest demo --out out/demo

# `check` runs lint, types and tests with whatever environment BIN points at:
# the locked .venv for `make test`, a throwaway one for `make test-latest`.
check:
	$(BIN)/ruff check apest tests bench
	$(BIN)/ruff format --check apest tests bench
	$(BIN)/mypy
	$(BIN)/pytest -q --doctest-modules apest tests

lint: $(STAMP)
	$(BIN)/ruff check apest tests bench
	$(BIN)/ruff format --check apest tests bench

typecheck: $(STAMP)
	$(BIN)/mypy

unit: $(STAMP)
	$(BIN)/pytest -q --doctest-modules apest tests

# under make test the VM tests must run: one that cannot boot fails, it does not skip
test: $(STAMP)
	APEST_REQUIRE_VM=1 $(MAKE) --no-print-directory check

# Planted bugs (tests/mutants/bugs.toml): each must fail a test; .ci/run runs this
# after make test (docs/testing.md).
mutants: $(STAMP)
	$(BIN)/python tests/mutants/plant.py

# Mutation testing of apest/core with mutmut, one module at a time, outside CI (long):
# `make mutation MODULE=weco` for one; without MODULE, every core module in turn.
MODULE ?=
mutation: $(STAMP)
	$(BIN)/python tests/mutants/mutation.py $(MODULE)

# The installed versions, one line each, and their hash (CI prints both).
freeze: $(STAMP)
	$(UV) pip freeze --python $(BIN)/python --exclude-editable | tee $(VENV)/freeze.txt
	@echo "pip freeze sha256: $$(sha256sum < $(VENV)/freeze.txt | cut -d' ' -f1)"

# Offline install bundles for a vehicle computer, from uv.lock (docs/daemon.md, Install):
# dist/apest-VERSION-linux-x86_64.tar.gz and -aarch64.tar.gz. Building needs the index
# (the downloads are kept in build/bundle-cache); installing does not.
bundle: $(STAMP)
	$(BIN)/python scripts/bundle.py --out dist

vm: $(STAMP)
	tests/vm/install-deps.sh
	$(BIN)/pytest -q tests/vm

bench: $(STAMP)
	$(BIN)/python bench/startup.py
	$(BIN)/python bench/core_tick.py
	$(BIN)/python bench/replay_speed.py
	$(BIN)/python bench/fit_speed.py
	$(BIN)/python bench/daemon_load.py --duration 30
	$(BIN)/python bench/observer_lag.py

# Refresh uv.lock to the newest releases pyproject.toml allows. Commit it on its
# own, after `make test` passes with it.
lock: $(UV)
	$(UV) lock --upgrade

# The tests against the newest releases (not the lock), in a throwaway environment,
# so a breaking release upstream shows up here before a user meets it.
LATEST := $(or $(APEST_LATEST_VENV),$(TMPDIR),/tmp)/apest-latest-venv
test-latest: $(UV)
	rm -rf $(LATEST)
	$(UV) venv -q $(LATEST)
	$(UV) pip install -q --python $(LATEST)/bin/python --resolution highest --upgrade -e '.[dev]'
	$(UV) pip freeze --python $(LATEST)/bin/python --exclude-editable
	$(MAKE) --no-print-directory check BIN=$(LATEST)/bin
	rm -rf $(LATEST)

clean:
	rm -rf $(VENV) $(TOOLS) out .mypy_cache .ruff_cache .pytest_cache
