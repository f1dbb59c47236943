# `pip install pre-commit && pre-commit install`: the checks CI runs before the tests
# (.ci/run), on every commit. Local hooks, so they use the project's own ruff and mypy pins.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check (pyproject.toml [tool.ruff])
        entry: python -m ruff check
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check (pyproject.toml [tool.ruff]; `ruff format` applies it)
        entry: python -m ruff format --check
        language: system
        types: [python]
      - id: mypy
        name: mypy (pyproject.toml [tool.mypy]: strict on planner/ and bridge/)
        entry: python -m mypy
        language: system
        types: [python]
        pass_filenames: false
