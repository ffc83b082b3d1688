# The two commands: `make run` and `make test`. Both set everything up on a fresh machine.
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
CONFIG ?= $(wildcard foldcell.toml)

.PHONY: run test lint typecheck contracts pytest soak soak-spread bench-api clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# Re-install whenever pyproject.toml changes.
$(VENV)/.installed-run: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-dev: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@ $(VENV)/.installed-run

run: $(VENV)/.installed-run
	$(BIN)/foldcell serve $(if $(CONFIG),--config $(CONFIG))

test: $(VENV)/.installed-dev lint typecheck contracts pytest

lint: $(VENV)/.installed-dev
	$(BIN)/ruff check .

typecheck: $(VENV)/.installed-dev
	$(BIN)/mypy

contracts: $(VENV)/.installed-dev
	$(BIN)/lint-imports

# pytest exits 5 when it collects nothing; that is not a failure of the gates before it.
pytest: $(VENV)/.installed-dev
	$(BIN)/pytest || [ $$? -eq 5 ]

soak: $(VENV)/.installed-dev
	$(BIN)/python scripts/crash_soak.py --trials 50

soak-spread: $(VENV)/.installed-dev
	$(BIN)/python scripts/crash_soak_spread.py --trials 20

bench-api: $(VENV)/.installed-dev
	$(BIN)/python scripts/bench_api_latency.py

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache .import_linter_cache
