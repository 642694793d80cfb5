# Shortcuts for the commands the README and CI use. `make help` lists them.
PYTHON ?= python3
LINT_PATHS = src tests benchmarks scripts
FORMAT_PATHS = $(LINT_PATHS) notebooks

.PHONY: help test lint format docs bench

help:
	@echo "make test    the test suite (the README's command: python3 -m pytest)"
	@echo "make lint    ruff check and ruff format --check"
	@echo "make format  ruff format (rewrites files)"
	@echo "make docs    regenerate docs/cli.md and docs/results.md"
	@echo "make bench   the benchmarks' quick invocations"

test:
	$(PYTHON) -m pytest

lint:
	$(PYTHON) -m ruff check $(LINT_PATHS)
	$(PYTHON) -m ruff format --check $(FORMAT_PATHS)

format:
	$(PYTHON) -m ruff format $(FORMAT_PATHS)
	jupytext --sync notebooks/*.py

docs:
	$(PYTHON) scripts/gen_docs.py

# Quick invocations; each script's --help lists the measurements it can make.
bench:
	$(PYTHON) benchmarks/bench_qlearning.py --seeds 10 --episodes 100
	$(PYTHON) benchmarks/bench_maxent.py --skip-comparison
	$(PYTHON) benchmarks/bench_npbrs.py --problem paper --chains 4
