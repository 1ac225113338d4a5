# The README's two commands: `make quickstart` and `make test`. Both create the venv first.
PYTHON ?= python3
VENV ?= .venv
# CPU wheel by default (a file of it lies on this machine kind); GPU users, as in the README:
#   make TORCH_SPEC="torch==2.13.0 --index-url https://download.pytorch.org/whl/cu128" quickstart
TORCH_SPEC ?= torch==2.13.0
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: help venv quickstart test test-slow test-postgres test-stack test-scale test-browser lint format bench clean report

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet $(TORCH_SPEC)
	$(BIN)/pip install --quiet -e ".[dev,postgres]"
	touch $(STAMP)

venv: $(STAMP) ## create .venv and install the package with its dev and postgres extras

quickstart: $(STAMP) ## train the four quickstart models (VAE-DMP, the AE-DMP twin, a joint DMP, a ProMP) on the humanoid clips
	$(BIN)/vaedmp quickstart

test: $(STAMP) ## run the test suite (without the slow and PostgreSQL tests)
	$(BIN)/pytest

test-slow: $(STAMP) ## run the slow tests
	$(BIN)/pytest -m slow

test-postgres: $(STAMP) ## run the PostgreSQL-backed sweep tests
	$(BIN)/pytest -m postgres

test-stack: $(STAMP) ## run docker/compose.yaml's sweep stack as local services, one worker killed
	$(BIN)/pytest -m stack

test-scale: $(STAMP) ## the load test: 32 sweep workers on PostgreSQL and through the gRPC storage proxy, 4 killed
	$(BIN)/pytest -m scale

test-browser: $(STAMP) ## open a recording in Rerun's web viewer in headless Chromium (installs Debian's chromium if missing)
	VAEDMP_INSTALL_CHROMIUM=1 $(BIN)/pytest -m browser

lint: $(STAMP) ## ruff check, ruff format --check and the import-linter layer contract
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks
	$(BIN)/lint-imports

format: $(STAMP) ## ruff format and ruff check --fix
	$(BIN)/ruff format src tests benchmarks
	$(BIN)/ruff check --fix src tests benchmarks

bench: $(STAMP) ## run the benchmarks
	$(BIN)/python benchmarks/run_all.py

report: $(STAMP) ## run the experiments and write reports/
	$(BIN)/vaedmp report

clean: ## remove .venv and the build outputs
	rm -rf $(VENV) build *.egg-info

help: ## list the targets, one line each
	@grep -E '^[a-zA-Z_-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/^([a-zA-Z_-]+):.*## (.*)/\1\t\2/' | expand -t 16
