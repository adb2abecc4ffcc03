# The two commands of the README: `make serve` (the main job) and `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
DB ?= sqlite:///runs/archive.db
HOST ?= 127.0.0.1
PORT ?= 8600

.PHONY: install install-dev serve test test-fast clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[archive]'
	touch $@

$(VENV)/.installed-dev: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $@ $(VENV)/.installed

install: $(VENV)/.installed
install-dev: $(VENV)/.installed-dev

serve: install
	mkdir -p runs
	$(BIN)/codesharp archive serve --db $(DB) --host $(HOST) --port $(PORT)

test: install-dev
	./scripts/ensure-postgres
	$(BIN)/python -m pytest -q

test-fast: install-dev
	./scripts/ensure-postgres
	$(BIN)/python -m pytest -q -m "not slow"

clean:
	rm -rf $(VENV) .pytest_cache
