"""The notebooks: every Jupytext source runs, and its paired .ipynb matches it without outputs.

`notebooks/*.py` (Jupytext percent format) are the source of truth; each has a paired
`.ipynb` generated from it (`jupytext --sync notebooks/*.py`), committed without outputs.
Each notebook is executed in memory (nothing is written back) in a fresh `python3` kernel
whose working directory is `notebooks/`, with `NPBRS_NOTEBOOK_SMALL=1` (the notebooks'
small settings) and the Agg backend.

Most of a notebook's time is JAX compiling (NPBRS alone takes about a minute in notebooks 3
and 4), which is single-threaded, so the notebooks run two at a time, one kernel per CPU
core: the selected notebooks are queued on the first test that needs them, and each test
waits for its own.
"""

import asyncio
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jupytext
import nbformat
import pytest
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
SOURCES = sorted(NOTEBOOK_DIR.glob("*.py"))
EXPECTED = [
    "01_environments_and_tasks",
    "02_inverse_rl",
    "03_npbrs_segmentation",
    "04_options_from_skills",
    "05_curriculum_and_transfer",
    "06_your_own_env_taxi",
]
CELL_TIMEOUT = 900  # seconds; a cell that compiles NPBRS takes about a minute on 2 cores


def _ids(paths):
    return [p.stem for p in paths]


def test_the_notebooks_are_there():
    missing = set(EXPECTED) - {p.stem for p in SOURCES}
    assert not missing, f"notebooks/ lacks {sorted(missing)}"


def _cells(notebook):
    return [(cell.cell_type, cell.source) for cell in notebook.cells]


@pytest.mark.parametrize("source", SOURCES, ids=_ids(SOURCES))
def test_paired_ipynb_is_in_sync_and_has_no_outputs(source):
    paired = source.with_suffix(".ipynb")
    assert paired.is_file(), f"{paired.name} is missing: run `jupytext --sync {source.name}`"
    assert _cells(jupytext.read(paired)) == _cells(jupytext.read(source)), (
        f"{paired.name} differs from {source.name}: run `jupytext --sync {source.name}`"
    )
    committed = nbformat.read(paired, as_version=4)
    for index, cell in enumerate(committed.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, (
                f"{paired.name} cell {index} has outputs; commit notebooks without them"
            )


def _execute(source: Path) -> None:
    """Run one notebook in a fresh kernel; raises `CellExecutionError` on a failing cell."""
    notebook = jupytext.read(source)
    env = dict(os.environ, NPBRS_NOTEBOOK_SMALL="1", MPLBACKEND="Agg", JAX_PLATFORMS="cpu")
    # XLA's LLVM optimisation of the NPBRS sweep is most of its compile time and buys
    # nothing for the few sweeps of the small settings: level 0 cuts the CPU time of the
    # NPBRS notebooks by about a quarter (notebook 3's results did not change). Every cell
    # still runs.
    env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} --xla_backend_optimization_level=0".strip()
    client = NotebookClient(
        notebook,
        kernel_name="python3",
        timeout=CELL_TIMEOUT,
        resources={"metadata": {"path": str(NOTEBOOK_DIR)}},
    )
    # The thread's own event loop, closed when done (`client.execute()` would leave one
    # open per thread, and pytest reports the unclosed loop as a warning).
    asyncio.run(client.async_execute(env=env))


@pytest.fixture(scope="module")
def executions(request):
    """{source: future} for the notebooks whose `test_notebook_runs` is selected."""
    selected = [
        item.callspec.params["source"]
        for item in request.session.items
        if getattr(item, "originalname", None) == "test_notebook_runs" and hasattr(item, "callspec")
    ]
    workers = max(1, min(2, os.cpu_count() or 1))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {source: pool.submit(_execute, source) for source in selected}
        try:
            yield futures
        finally:
            for future in futures.values():
                future.cancel()


@pytest.mark.parametrize("source", SOURCES, ids=_ids(SOURCES))
def test_notebook_runs(source, executions):
    try:
        executions[source].result()
    except CellExecutionError as err:  # the failing cell's source and traceback
        pytest.fail(f"{source.name} failed:\n{err}", pytrace=False)
