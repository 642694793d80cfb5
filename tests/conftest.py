"""Test setup: JAX on the CPU, float32, every test seeds its own keys."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
# The CLI's on-disk compilation cache goes to a fresh folder per test session, never to the
# user's home (and a cached program cannot make a test pass that a compiled one fails).
if "NPBRS_CACHE_DIR" not in os.environ:
    import tempfile

    os.environ["NPBRS_CACHE_DIR"] = tempfile.mkdtemp(prefix="npbrs-test-jax-cache-")

import gc

import jax
import pytest

# Every test shares the session's compilation cache (as the CLI's own tests already did
# once they had run `npbrs.cli.main`): a program compiled again after the module clean-up
# below, or in the other xdist worker, is read back instead (an identical program).
jax.config.update("jax_compilation_cache_dir", os.environ["NPBRS_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _memory_mappings() -> int:
    try:
        with open(f"/proc/{os.getpid()}/maps") as maps:
            return sum(1 for _ in maps)
    except OSError:  # not Linux
        return 0


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """Free every compiled program after a test module once the process holds many.

    XLA maps each compiled program's code into memory (about 3 mappings each); one process
    running the whole suite crossed Linux's default limit of 65 530 mappings
    (`vm.max_map_count`) in `test_segment.py` and died with SIGABRT or SIGSEGV. Clearing
    after every module would recompile hundreds of small programs, so only past half the
    limit.
    """
    yield
    if _memory_mappings() > 30_000:
        jax.clear_caches()
        gc.collect()
