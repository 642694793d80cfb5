"""Test setup: JAX on the CPU, float32, every test seeds its own keys."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
# The CLI's on-disk compilation cache goes to a fresh folder per test session, never to the
# user's home (and a cached program cannot make a test pass that a compiled one fails).
if "NPBRS_CACHE_DIR" not in os.environ:
    import tempfile

    os.environ["NPBRS_CACHE_DIR"] = tempfile.mkdtemp(prefix="npbrs-test-jax-cache-")
