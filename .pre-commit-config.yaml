# pre-commit install: the linter and format check that scripts/test.sh (and so CI) runs, before each commit.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check (pyproject.toml)
        entry: .venv/bin/ruff check
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format (pyproject.toml)
        entry: .venv/bin/ruff format --check
        language: system
        types: [python]
