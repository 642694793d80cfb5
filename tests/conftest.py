"""Test setup: JAX on the CPU, float32, every test seeds its own keys."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
