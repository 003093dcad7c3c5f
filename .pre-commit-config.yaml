# Optional git hooks (CONTRIBUTING.md, "Running things"): `pip install pre-commit` and
# `pre-commit install` yourself; the project does not install pre-commit. Every hook runs
# the tool already on PATH (language: system: nothing is downloaded), so activate .venv
# or put .venv/bin first on PATH; the versions are pyproject's dev pins.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: ruff format --force-exclude
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy
        # the whole configured tree (pyproject's [tool.mypy] files), not the staged files:
        # a change can break a module it does not touch
        entry: mypy
        language: system
        types_or: [python, pyi]
        pass_filenames: false
        require_serial: true
