"""The dissertation's chapter-4 experiments, one module each, callable from Python and the CLI.

Each module has a frozen ``Config`` dataclass with the dissertation's settings as defaults
and a ``run(config, out_dir, ...) -> dict`` that writes figures and ``results.json``.

`npbrs.experiments.compare` is the exception, a tool rather than an experiment of the
dissertation: `compare` runs NPBRS inference settings on the same demonstrations over
several seeds, on any executor (`npbrs.executors`), into a `ComparisonResult`
(`npbrs.experiments.compare_report`) whose ``write(out_dir)`` gives ``comparison.md``,
``.csv``, ``.json`` and ``.png``.
`npbrs.experiments.protocol` is not the dissertation's either: it measures how q_init and
the learner decide the curriculum's headline (``protocol.json``, ``protocol.md``).
"""
