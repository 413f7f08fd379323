# Two commands for a fresh machine with Python 3.11: `make run` and `make test`.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
JS_STAMP := node_modules/.installed
BIOME  := node_modules/.bin/biome
RAY_STAMP := $(VENV)/.installed-ray
HOST   ?= 127.0.0.1
PORT   ?= 8000
# `make test` in two processes (pytest-xdist): its slow tests mostly wait on servers, workers and
# browsers, so two share 2 cores well (docs/benchmarks_tests.md); the fast tests of `make check`
# keep the cores busy and run in one.
TEST_PROCS ?= 2

.PHONY: run test check lint format bench chromium postgres node clean

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# Reinstall whenever the pins change.
$(STAMP): pyproject.toml | $(VENV)/bin/python
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# The Ray executor's tests need a real Ray; `make run` (local executor) does not.
$(RAY_STAMP): pyproject.toml | $(STAMP)
	$(PY) -m pip install --quiet -e '.[test,ray]'
	touch $(RAY_STAMP)

# Browser tests drive Debian's Chromium; playwright cannot download browsers here.
chromium:
	@command -v chromium >/dev/null 2>&1 || { \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; }

# Biome (JS lint + format) comes from npm; Debian's nodejs/npm when the machine has none.
node:
	@command -v npm >/dev/null 2>&1 || { \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq nodejs npm; }

# Reinstall whenever the pinned JS tooling changes.
$(JS_STAMP): package.json package-lock.json | node
	npm ci --no-audit --no-fund --loglevel=error
	touch $(JS_STAMP)

# The backend tests start a throwaway PostgreSQL 15 cluster from Debian's server binaries.
postgres:
	@test -x /usr/lib/postgresql/15/bin/initdb || { \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql-15; }

run: $(STAMP)
	$(VENV)/bin/ugarl serve --host $(HOST) --port $(PORT)

lint: $(STAMP) $(JS_STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy
	$(BIOME) check --error-on-warnings frontend

format: $(STAMP) $(JS_STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .
	$(BIOME) format --write frontend
	$(BIOME) check --write frontend

test: $(STAMP) $(RAY_STAMP) chromium postgres lint
	$(PY) -m pytest -q -n $(TEST_PROCS) --dist loadfile

# The development loop: lint (with the type checker) and the fast tests on SQLite; `make test`
# runs everything on both stores, browsers, learning and end-to-end tests included.
check: $(STAMP) $(RAY_STAMP) chromium postgres lint
	UGARL_TEST_STORES=sqlite $(PY) -m pytest -q -m "not slow and not browser"

bench: $(STAMP)
	$(VENV)/bin/ugarl bench

clean:
	rm -rf $(VENV) node_modules artifacts .pytest_cache .ruff_cache .mypy_cache
