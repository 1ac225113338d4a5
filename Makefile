# The README's two commands: `make quickstart` and `make test`. Both create the venv first.
PYTHON ?= python3
VENV ?= .venv
# CPU wheel by default (a file of it lies on this machine kind); GPU users: make TORCH_SPEC="torch==2.14.1" ...
TORCH_SPEC ?= torch==2.13.0
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv quickstart test test-slow test-postgres lint format bench clean report

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet "$(TORCH_SPEC)"
	$(BIN)/pip install --quiet -e ".[dev]"
	touch $(STAMP)

venv: $(STAMP)

quickstart: $(STAMP)
	$(BIN)/vaedmp quickstart

test: $(STAMP)
	$(BIN)/pytest

test-slow: $(STAMP)
	$(BIN)/pytest -m slow

test-postgres: $(STAMP)
	$(BIN)/pytest -m postgres

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

format: $(STAMP)
	$(BIN)/ruff format src tests benchmarks
	$(BIN)/ruff check --fix src tests benchmarks

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

report: $(STAMP)
	$(BIN)/vaedmp report

clean:
	rm -rf $(VENV) build *.egg-info
