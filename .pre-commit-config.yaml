# Local hooks only: CI and these machines reach no hook repositories. ruff and mypy come from
# the project's test extra (`./dev test` installs them into .venv).
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff (lint)
        entry: .venv/bin/ruff check
        language: system
        types: [python]
      - id: mypy
        name: mypy (rig, controllers)
        entry: .venv/bin/mypy
        language: system
        types: [python]
        pass_filenames: false
