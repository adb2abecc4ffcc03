# The two commands of the README: `make run` (the main job: the embedded demo) and `make test`.
# `make serve` serves only the archive; `make run ARGS='--iterations 2'` passes options on.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
DB ?= sqlite:///runs/archive.db
HOST ?= 127.0.0.1
PORT ?= 8600
# Test processes (pytest-xdist workers); whole files go to one worker, the longest first;
# the 30 slowest steps are listed at the end (what to make faster).
TEST_WORKERS ?= 2
PYTEST := $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder --durations=30

.PHONY: install install-run install-dev run serve lint test test-fast clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[archive]'
	touch $@

$(VENV)/.installed-dev: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $@ $(VENV)/.installed $(VENV)/.installed-run

$(VENV)/.installed-run: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[run]'
	touch $@ $(VENV)/.installed

install: $(VENV)/.installed
install-run: $(VENV)/.installed-run
install-dev: $(VENV)/.installed-dev

run: install-run
	$(BIN)/codesharp run $(ARGS)

serve: install
	mkdir -p runs
	$(BIN)/codesharp archive serve --db $(DB) --host $(HOST) --port $(PORT)

lint: install-dev
	$(BIN)/ruff check .

test: install-dev
	./scripts/ensure-postgres
	./scripts/ensure-package chromium chromium "the archive page's browser tests"
	./scripts/ensure-package docker-compose docker-compose "the compose file's tests"
	ulimit -c $$(ulimit -H -c) && $(PYTEST)  # core dumps: a crashed worker's native backtrace

test-fast: install-dev
	./scripts/ensure-postgres
	./scripts/ensure-package chromium chromium "the archive page's browser tests"
	./scripts/ensure-package docker-compose docker-compose "the compose file's tests"
	ulimit -c $$(ulimit -H -c) && $(PYTEST) -m "not slow"

clean:
	rm -rf $(VENV) .pytest_cache
