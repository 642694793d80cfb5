# pre-commit install   (then every commit runs these; `pre-commit run --all-files` by hand)
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8  # the ruff the test extra installs here (`ruff --version`)
    hooks:
      - id: ruff-check
        args: [src, tests, benchmarks, scripts]
        pass_filenames: false
      - id: ruff-format
        files: ^(src|tests|benchmarks|scripts|notebooks)/
