# Two entry points (see README):
#   make run   - install into .venv and run `furutagen reproduce` (writes results/report.md)
#   make test  - install everything (Python test extra, SUNDIALS when root) and run the tests
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin

.PHONY: run test install install-test system-deps clean

run: install
	$(BIN)/furutagen reproduce --out results

# one pytest worker per core (pytest-xdist), a test file per worker: the files' module fixtures
# are built once, and the C cache's builds are atomic renames, so workers can share it
test: install-test system-deps
	$(BIN)/python -m pytest -n auto --dist loadfile

install: $(VENV)/.installed
install-test: $(VENV)/.installed-test

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: $(VENV)/.installed
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

system-deps:
	sh scripts/install-system-deps.sh

clean:
	rm -rf $(VENV) results build
