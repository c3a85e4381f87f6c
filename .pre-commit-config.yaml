# pre-commit hooks (https://pre-commit.com): `pip install pre-commit && pre-commit install`.
# The same two checks as the README's test command (`ruff check .`, `ruff format --check .`), on the staged
# files. Keep `rev` at the ruff version the test extra installs (`ruff --version`; `pre-commit autoupdate`).
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8
    hooks:
      - id: ruff-check
      - id: ruff-format
