"""The dissertation's chapter-4 experiments, one module each, callable from Python and the CLI.

Each module has a frozen ``Config`` dataclass with the dissertation's settings as defaults
and a ``run(config, out_dir, ...) -> dict`` that writes figures and ``results.json``.
"""
