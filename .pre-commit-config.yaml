# The same gates as `make test`, run on every commit: `.venv/bin/pre-commit install` once.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy
        entry: .venv/bin/mypy
        language: system
        pass_filenames: false
        types: [python]
      - id: import-contracts
        name: import-linter contracts
        entry: .venv/bin/lint-imports
        language: system
        pass_filenames: false
        types: [python]
