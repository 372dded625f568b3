# pre-commit install   (then ruff and mypy run on every commit; `pre-commit run --all-files` by hand)
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8
    hooks:
      - id: ruff
        args: [--fix]
      - id: ruff-format
  - repo: local
    hooks:
      - id: mypy
        name: mypy (pyproject.toml's [tool.mypy])
        entry: mypy
        language: system
        pass_filenames: false
        types: [python]
