# pre-commit hooks: `pre-commit install` once, then they run on every commit (or
# `pre-commit run --all-files`). They use the project's own tools in .venv (`make venv`):
# `language: system` hooks download nothing.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types_or: [python, pyi]
        require_serial: true
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/ruff format --check --force-exclude
        language: system
        types_or: [python, pyi]
        require_serial: true
      - id: lint-imports
        name: import-linter (layer contract)
        entry: .venv/bin/lint-imports
        language: system
        pass_filenames: false
        types: [python]
