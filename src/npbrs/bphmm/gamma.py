"""Exact Gamma(shape, 1) draws for many shapes at once, at a fraction of `jax.random.gamma`'s cost.

`jax.random.gamma` runs a rejection loop per element with its own key splitting; for the
hundred thousand transition weights a curriculum-sized sweep draws, that was 2 µs a draw on
the CPU. Here every element makes one Marsaglia–Tsang attempt together (Marsaglia & Tsang
2000: x ~ N(0, 1), v = (1 + c x)^3, accept if log u < x²/2 + d − d v + d log v, with
d = a − 1/3 and c = 1 / sqrt(9 d), which accepts with probability above 0.95 for every
a ≥ 1), and the few rejected elements are gathered into a small buffer that repeats the
attempt until each has accepted. Shapes below 1 use the boost Gamma(a) = Gamma(a + 1) U^(1/a).
Every accepted value is an exact draw (up to float32 resolution): rejection sampling
repeated until acceptance, element by element, with fresh randomness in each attempt.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

__all__ = ["gamma"]

#: The buffer of rejected elements holds RETRY_BUFFER + n / RETRY_FRACTION of n elements:
#: at most 5% are rejected in the first attempt, so more than that (which would make the
#: rest fall back to attempts on the whole array) is vanishingly rare for large n.
RETRY_BUFFER = 1024
RETRY_FRACTION = 12


def _attempt(key, d, c):
    key_normal, key_uniform = jax.random.split(key)
    x = jax.random.normal(key_normal, d.shape, d.dtype)
    u = jax.random.uniform(key_uniform, d.shape, d.dtype)
    v = (1.0 + c * x) ** 3
    positive = v > 0
    log_v = jnp.log(jnp.where(positive, v, 1.0))
    accept = positive & (jnp.log(u) < 0.5 * x * x + d - d * v + d * log_v)
    return d * v, accept


def _retry(key, values, accepted, d, c):
    """Repeat the attempt for the elements not accepted yet (flat arrays) until all are."""

    def body(carry):
        key, values, accepted = carry
        key, key_attempt = jax.random.split(key)
        new, ok = _attempt(key_attempt, d, c)
        take = ~accepted & ok
        return key, jnp.where(take, new, values), accepted | ok

    return jax.lax.while_loop(lambda carry: ~jnp.all(carry[2]), body, (key, values, accepted))[1]


@jax.jit
def gamma(key: jax.Array, shape: ArrayLike) -> jax.Array:
    """Gamma(shape, 1) draws, one per element of ``shape`` (float, > 0; float32 by default).

    Args:
        key: a JAX PRNG key.
        shape: float[...] shape parameters.

    Returns:
        float[...] draws (the dtype of ``shape``).
    """
    shape = jnp.asarray(shape)
    if not jnp.issubdtype(shape.dtype, jnp.floating):
        shape = shape.astype(jnp.float32)
    flat = shape.ravel()
    boost = flat < 1.0
    a = jnp.where(boost, flat + 1.0, flat)
    d = a - 1.0 / 3.0
    c = 1.0 / jnp.sqrt(9.0 * d)
    key_first, key_buffer, key_rest, key_boost = jax.random.split(key, 4)
    values, accepted = _attempt(key_first, d, c)
    # The rejected elements (at most about 5%) into a buffer, retried there until accepted.
    size = min(RETRY_BUFFER + flat.size // RETRY_FRACTION, flat.size)
    # unused buffer entries point past the end: their (clamped) reads are ignored as
    # accepted, and their writes are dropped
    index = jnp.nonzero(~accepted, size=size, fill_value=flat.size)[0]
    in_buffer = index < flat.size
    retried = _retry(key_buffer, values[index], ~in_buffer, d[index], c[index])
    values = values.at[index].set(retried, mode="drop")
    accepted = accepted.at[index].set(True, mode="drop")
    values = _retry(key_rest, values, accepted, d, c)  # none left, but for the overflow case
    u = jax.random.uniform(key_boost, flat.shape, flat.dtype)
    values = jnp.where(boost, values * u ** (1.0 / jnp.where(boost, flat, 1.0)), values)
    return values.reshape(shape.shape)
