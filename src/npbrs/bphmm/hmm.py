"""Hidden-Markov-model inference for one trajectory: forward filtering, backward sampling.

The hidden state z_t ∈ {0, …, K−1} is the skill active at time t; K is the padded number of
skill slots (``K_max``) and a boolean mask ``active[K]`` says which slots belong to the
trajectory's feature row f_i. The model for one trajectory of ``length`` real steps is

    p(z_0 = k)               = initial[k]                 (0 unless active[k])
    p(z_t = k | z_{t−1} = j) = transition[j, k]           (0 unless active[j] and active[k])
    log p(a_t | z_t = k)     = log_likelihoods[t, k]      (the emission cache)

and everything is computed in log space with ``logsumexp``.

Conventions shared by every function here:

- **Inactive skills** have probability exactly 0: entries of ``log_likelihoods``,
  ``log_transition`` and ``log_initial`` that involve an inactive slot are never read
  (they may hold −inf, +inf, NaN or any other garbage) and are replaced by −inf with
  ``jnp.where``. The rows of ``log_transition`` and ``log_initial`` are expected to be
  normalised *over the active slots*; they are not renormalised here.
- **Padding in time**: trajectories of different lengths share a common ``T``; steps with
  ``t ≥ length`` are padding and contribute nothing (their likelihood entries are never
  read either). ``length=None`` means ``T``; lengths above ``T`` act as ``T`` and
  negative lengths as 0.
- **No NaN ever**: an active skill may have −inf likelihood at some step. If *every*
  active skill is impossible at some step (or no slot is active), the log marginal
  likelihood is −inf and the filtered distribution of that step falls back to uniform over
  the active slots (likewise in backward sampling when no state can reach z_{t+1}), so that
  draws stay valid active states and nothing is NaN. Finite inputs never hit the fallback.
- Padded steps of a draw hold ``PADDING_STATE = -1``. ``jax.nn.one_hot(-1, K)`` is the
  zero vector, so one-hot statistics of a draw ignore padding without extra masking. A
  trajectory with no active slot gets ``PADDING_STATE`` everywhere.

Single-trajectory functions are batched by ``jax.vmap``; ``forward_filter_batch`` and
``ffbs_batch`` are the vmapped versions over N trajectories with per-trajectory active
masks [N, K], transitions [N, K, K], initial distributions [N, K] and lengths [N].
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp

from npbrs.errors import InputError

__all__ = [
    "PADDING_STATE",
    "FilterResult",
    "PosteriorSample",
    "SegmentCounts",
    "forward_filter",
    "backward_sample",
    "ffbs",
    "forward_filter_batch",
    "ffbs_batch",
    "segment_counts",
]

PADDING_STATE = -1
"""Value of the hidden state at padded time steps (t ≥ length) in every draw."""


class FilterResult(NamedTuple):
    """Output of the forward filter.

    Attributes:
        log_marginal_likelihood: float[] — log p(a_{0:length−1}); 0 when length is 0, −inf
            when the observations are impossible.
        filtered_log_probs: float[T, K] — log p(z_t = k | a_{0:t}); −inf on inactive slots.
            For padded steps t ≥ length the row repeats the last real row (the prior
            ``log_initial`` when length is 0).
    """

    log_marginal_likelihood: jax.Array
    filtered_log_probs: jax.Array


class PosteriorSample(NamedTuple):
    """A draw of the hidden states from p(z | a) and the log marginal likelihood.

    Attributes:
        states: int32[T] — z_t for t < length, ``PADDING_STATE`` (−1) for t ≥ length.
        log_marginal_likelihood: float[] — log p(a_{0:length−1}).
    """

    states: jax.Array
    log_marginal_likelihood: jax.Array


class SegmentCounts(NamedTuple):
    """Sufficient statistics of a state sequence for the transition-weight update.

    Attributes:
        transition_counts: int32[K, K] — N_jk = #{t : t + 1 < length, z_t = j, z_{t+1} = k}.
        initial_state: int32[] — z_0, or ``PADDING_STATE`` when length is 0.
    """

    transition_counts: jax.Array
    initial_state: jax.Array


def _check_shapes(log_likelihoods, log_transition, log_initial, active, batch_rank: int):
    """Raise ``InputError`` unless the shapes are [*B, T, K], [*B, K, K], [*B, K], [*B, K]."""
    log_likelihoods = jnp.asarray(log_likelihoods)
    log_transition = jnp.asarray(log_transition)
    log_initial = jnp.asarray(log_initial)
    active = jnp.asarray(active)
    if log_likelihoods.ndim != batch_rank + 2:
        raise InputError(
            f"log_likelihoods must have {batch_rank + 2} dimensions "
            f"({'[N, T, K]' if batch_rank else '[T, K]'}), got shape {log_likelihoods.shape}"
        )
    batch_shape = log_likelihoods.shape[:batch_rank]
    num_states = log_likelihoods.shape[-1]
    expected = {
        "log_transition": (log_transition, (*batch_shape, num_states, num_states)),
        "log_initial": (log_initial, (*batch_shape, num_states)),
        "active": (active, (*batch_shape, num_states)),
    }
    for name, (array, shape) in expected.items():
        if array.shape != shape:
            raise InputError(
                f"{name} must have shape {shape} to match log_likelihoods of shape "
                f"{log_likelihoods.shape}, got {array.shape}"
            )
    if active.dtype != jnp.bool_:
        raise InputError(f"active must be a boolean mask, got dtype {active.dtype}")
    return log_likelihoods, log_transition, log_initial, active


def _float_dtype(*arrays):
    dtype = jnp.result_type(*arrays)
    return dtype if jnp.issubdtype(dtype, jnp.floating) else jnp.result_type(float)


def _masked_parameters(log_transition, log_initial, active, dtype):
    """Replace every entry that involves an inactive slot by −inf (no NaN can leak)."""
    negative_infinity = jnp.array(-jnp.inf, dtype)
    pair_active = active[:, None] & active[None, :]
    masked_transition = jnp.where(pair_active, log_transition.astype(dtype), negative_infinity)
    masked_initial = jnp.where(active, log_initial.astype(dtype), negative_infinity)
    return masked_transition, masked_initial


def _uniform_over_active(active, dtype):
    """log of the uniform distribution over the active slots; all −inf if none is active."""
    num_active = jnp.sum(active)
    log_uniform = -jnp.log(jnp.maximum(num_active, 1).astype(dtype))
    return jnp.where(active, log_uniform, jnp.array(-jnp.inf, dtype))


def _safe_log_normalize(log_weights, fallback):
    """Normalise ``log_weights`` [K]; return ``fallback`` [K] if their total is 0 (or ∞)."""
    log_total = logsumexp(log_weights)
    is_finite = jnp.isfinite(log_total)
    normalised = log_weights - jnp.where(is_finite, log_total, 0.0)
    return jnp.where(is_finite, normalised, fallback), log_total


def _resolve_length(length, num_timesteps):
    if length is None:
        return jnp.asarray(num_timesteps, jnp.int32)
    length = jnp.asarray(length)
    if length.ndim != 0 or not jnp.issubdtype(length.dtype, jnp.integer):
        raise InputError(
            f"length must be an integer scalar, got dtype {length.dtype} and shape {length.shape}"
        )
    return jnp.clip(length.astype(jnp.int32), 0, num_timesteps)


@jax.jit
def _forward_filter(log_likelihoods, log_transition, log_initial, active, length):
    # The recursion runs on probabilities rescaled at every step (the scaled forward
    # algorithm): a K-vector times a K x K matrix instead of a logsumexp over K x K
    # exponentials, ten times less work at K = 10. The emissions are shifted by their
    # largest active entry before exponentiating, and the log normaliser adds it back.
    dtype = _float_dtype(log_likelihoods, log_transition, log_initial)
    num_timesteps = log_likelihoods.shape[0]
    log_transition, log_initial = _masked_parameters(log_transition, log_initial, active, dtype)
    transition, initial = jnp.exp(log_transition), jnp.exp(log_initial)
    negative_infinity = jnp.array(-jnp.inf, dtype)
    fallback = jnp.exp(_uniform_over_active(active, dtype))

    def step(filtered_previous, inputs):
        t, log_likelihood_t = inputs
        is_real = t < length
        # p(z_t | a_{0:t-1}): the prior at t = 0, else the filter pushed through the chain.
        predicted = jnp.where(t == 0, initial, filtered_previous @ transition)
        emission = jnp.where(active & is_real, log_likelihood_t.astype(dtype), negative_infinity)
        peak = jnp.max(emission)
        shift = jnp.where(jnp.isfinite(peak), peak, jnp.zeros((), dtype))
        weights = predicted * jnp.exp(emission - shift)
        total = jnp.sum(weights)
        possible = (total > 0) & jnp.isfinite(total)
        filtered = jnp.where(possible, weights / jnp.where(possible, total, 1.0), fallback)
        log_normalizer = jnp.where(possible, jnp.log(jnp.where(possible, total, 1.0)) + shift,
                                   negative_infinity)
        filtered = jnp.where(is_real, filtered, filtered_previous)
        log_increment = jnp.where(is_real, log_normalizer, jnp.zeros((), dtype))
        return filtered, (filtered, log_increment)

    timesteps = jnp.arange(num_timesteps)
    _, (filtered_probs, log_increments) = jax.lax.scan(
        step, initial, (timesteps, log_likelihoods)
    )
    filtered_log_probs = jnp.where(active, jnp.log(filtered_probs), negative_infinity)
    return FilterResult(jnp.sum(log_increments), filtered_log_probs)


def forward_filter(
    log_likelihoods: jax.Array,
    log_transition: jax.Array,
    log_initial: jax.Array,
    active: jax.Array,
    length: jax.Array | int | None = None,
) -> FilterResult:
    """Forward algorithm in log space for one (possibly padded) trajectory.

    With predicted_0 = log_initial and, for t ≥ 1,
    predicted_t[k] = logsumexp_j(filtered_{t−1}[j] + log_transition[j, k]):

        c_t           = logsumexp_k(predicted_t[k] + log_likelihoods[t, k])
        filtered_t[k] = predicted_t[k] + log_likelihoods[t, k] − c_t
        log p(a_{0:length−1}) = Σ_{t < length} c_t.

    Args:
        log_likelihoods: float[T, K] — log p(a_t | s_t, z_t = k).
        log_transition: float[K, K] — log π[j, k], rows normalised over the active slots.
        log_initial: float[K] — log p(z_0 = k), normalised over the active slots.
        active: bool[K] — the slots in the trajectory's feature row.
        length: int[] — number of real steps; ``None`` means T.

    Returns:
        ``FilterResult(log_marginal_likelihood float[], filtered_log_probs float[T, K])``.
    """
    arrays = _check_shapes(log_likelihoods, log_transition, log_initial, active, batch_rank=0)
    length = _resolve_length(length, arrays[0].shape[0])
    return _forward_filter(*arrays, length)


@jax.jit
def _backward_sample(key, filtered_log_probs, log_transition, active, length):
    dtype = filtered_log_probs.dtype
    num_timesteps = filtered_log_probs.shape[0]
    log_transition, _ = _masked_parameters(
        log_transition, jnp.zeros(active.shape, dtype), active, dtype
    )
    fallback = _uniform_over_active(active, dtype)
    # Gumbel-max sampling: argmax_j(log_weights[j] + G_j) ~ Categorical(softmax(log_weights)).
    gumbel_noise = jax.random.gumbel(key, filtered_log_probs.shape, dtype)

    def step(next_state, inputs):
        t, gumbel_t, filtered_t = inputs
        filtered_t = jnp.where(active, filtered_t, jnp.array(-jnp.inf, dtype))
        # p(z_t | z_{t+1}, a_{0:t}) ∝ filtered_t[j] · π[j, z_{t+1}]; the last real step
        # samples from the filter itself.
        is_last = t == length - 1
        into_next = log_transition[:, jnp.maximum(next_state, 0)]
        log_weights = jnp.where(is_last, filtered_t, filtered_t + into_next)
        # If z_{t+1} cannot be reached from any state (only possible when the observations
        # have probability 0), fall back to the filter, then to uniform over the active.
        log_weights, _ = _safe_log_normalize(
            log_weights, _safe_log_normalize(filtered_t, fallback)[0]
        )
        drawn = jnp.argmax(log_weights + gumbel_t).astype(jnp.int32)
        state = jnp.where(t < length, drawn, jnp.int32(PADDING_STATE))
        return state, state

    inputs = (jnp.arange(num_timesteps), gumbel_noise, filtered_log_probs)
    _, states = jax.lax.scan(step, jnp.int32(PADDING_STATE), inputs, reverse=True)
    return jnp.where(jnp.any(active), states, jnp.int32(PADDING_STATE))


def backward_sample(
    key: jax.Array,
    filtered_log_probs: jax.Array,
    log_transition: jax.Array,
    active: jax.Array,
    length: jax.Array | int | None = None,
) -> jax.Array:
    """Draw z_{0:T−1} from p(z | a) given the forward filter (backward sampling).

    z_{length−1} ~ filtered_{length−1}; for t < length − 1,
    p(z_t = j | z_{t+1}, a) ∝ exp(filtered_t[j]) · π[j, z_{t+1}].

    Args:
        key: PRNG key.
        filtered_log_probs: float[T, K] — from ``forward_filter``.
        log_transition: float[K, K] — the same transition as given to ``forward_filter``.
        active: bool[K] — the same mask as given to ``forward_filter``.
        length: int[] — number of real steps; ``None`` means T.

    Returns:
        int32[T] — the states; ``PADDING_STATE`` (−1) for t ≥ length.
    """
    filtered_log_probs = jnp.asarray(filtered_log_probs)
    if filtered_log_probs.ndim != 2:
        raise InputError(
            f"filtered_log_probs must have shape [T, K], got {filtered_log_probs.shape}"
        )
    num_timesteps, num_states = filtered_log_probs.shape
    arrays = _check_shapes(
        filtered_log_probs, log_transition, jnp.zeros(num_states), active, batch_rank=0
    )
    length = _resolve_length(length, num_timesteps)
    return _backward_sample(key, arrays[0], arrays[1], arrays[3], length)


def ffbs(
    key: jax.Array,
    log_likelihoods: jax.Array,
    log_transition: jax.Array,
    log_initial: jax.Array,
    active: jax.Array,
    length: jax.Array | int | None = None,
) -> PosteriorSample:
    """Forward filtering, backward sampling: one exact draw of z from p(z | a).

    Args:
        key: PRNG key.
        log_likelihoods: float[T, K].
        log_transition: float[K, K].
        log_initial: float[K].
        active: bool[K].
        length: int[] — number of real steps; ``None`` means T.

    Returns:
        ``PosteriorSample(states int32[T], log_marginal_likelihood float[])``.
    """
    filter_result = forward_filter(log_likelihoods, log_transition, log_initial, active, length)
    states = backward_sample(key, filter_result.filtered_log_probs, log_transition, active, length)
    return PosteriorSample(states, filter_result.log_marginal_likelihood)


def _resolve_lengths(lengths, num_trajectories, num_timesteps):
    if lengths is None:
        return jnp.full((num_trajectories,), num_timesteps, jnp.int32)
    lengths = jnp.asarray(lengths)
    if lengths.shape != (num_trajectories,) or not jnp.issubdtype(lengths.dtype, jnp.integer):
        raise InputError(
            f"lengths must be integers of shape ({num_trajectories},), got dtype "
            f"{lengths.dtype} and shape {lengths.shape}"
        )
    return jnp.clip(lengths.astype(jnp.int32), 0, num_timesteps)


def forward_filter_batch(
    log_likelihoods: jax.Array,
    log_transition: jax.Array,
    log_initial: jax.Array,
    active: jax.Array,
    lengths: jax.Array | None = None,
) -> FilterResult:
    """``forward_filter`` over N trajectories padded to a common T.

    Args:
        log_likelihoods: float[N, T, K].
        log_transition: float[N, K, K].
        log_initial: float[N, K].
        active: bool[N, K].
        lengths: int[N]; ``None`` means all T.

    Returns:
        ``FilterResult(log_marginal_likelihood float[N], filtered_log_probs float[N, T, K])``.
    """
    arrays = _check_shapes(log_likelihoods, log_transition, log_initial, active, batch_rank=1)
    num_trajectories, num_timesteps, _ = arrays[0].shape
    lengths = _resolve_lengths(lengths, num_trajectories, num_timesteps)
    return jax.vmap(_forward_filter)(*arrays, lengths)


def ffbs_batch(
    key: jax.Array,
    log_likelihoods: jax.Array,
    log_transition: jax.Array,
    log_initial: jax.Array,
    active: jax.Array,
    lengths: jax.Array | None = None,
) -> PosteriorSample:
    """``ffbs`` over N trajectories padded to a common T, one subkey per trajectory.

    Args:
        key: PRNG key (split into N subkeys).
        log_likelihoods: float[N, T, K].
        log_transition: float[N, K, K].
        log_initial: float[N, K].
        active: bool[N, K].
        lengths: int[N]; ``None`` means all T.

    Returns:
        ``PosteriorSample(states int32[N, T], log_marginal_likelihood float[N])``.
    """
    arrays = _check_shapes(log_likelihoods, log_transition, log_initial, active, batch_rank=1)
    num_trajectories, num_timesteps, _ = arrays[0].shape
    lengths = _resolve_lengths(lengths, num_trajectories, num_timesteps)
    log_likelihoods, log_transition, log_initial, active = arrays

    def one(key_i, log_likelihoods_i, log_transition_i, log_initial_i, active_i, length_i):
        filter_result = _forward_filter(
            log_likelihoods_i, log_transition_i, log_initial_i, active_i, length_i
        )
        states = _backward_sample(
            key_i, filter_result.filtered_log_probs, log_transition_i, active_i, length_i
        )
        return PosteriorSample(states, filter_result.log_marginal_likelihood)

    keys = jax.random.split(key, num_trajectories)
    return jax.vmap(one)(keys, log_likelihoods, log_transition, log_initial, active, lengths)


@functools.partial(jax.jit, static_argnames="num_states")
def segment_counts(states: jax.Array, length: jax.Array, num_states: int) -> SegmentCounts:
    """Transition counts and first state of a (padded) state sequence.

    Args:
        states: int[T] — a draw, e.g. ``PosteriorSample.states``; entries at t ≥ length are
            ignored whatever they hold.
        length: int[] — number of real steps.
        num_states: K (static).

    Returns:
        ``SegmentCounts(transition_counts int32[K, K], initial_state int32[])`` with
        N_jk = #{t : t + 1 < length, z_t = j, z_{t+1} = k}. Batch with
        ``jax.vmap(segment_counts, in_axes=(0, 0, None))``.
    """
    states = jnp.asarray(states, jnp.int32)
    num_timesteps = states.shape[0]
    length = jnp.clip(jnp.asarray(length, jnp.int32), 0, num_timesteps)
    is_pair = jnp.arange(num_timesteps - 1) + 1 < length
    previous = jax.nn.one_hot(states[:-1], num_states, dtype=jnp.int32)
    following = jax.nn.one_hot(states[1:], num_states, dtype=jnp.int32)
    transition_counts = (previous * is_pair[:, None]).T @ following
    initial_state = jnp.where(length > 0, states[0], jnp.int32(PADDING_STATE))
    return SegmentCounts(transition_counts, initial_state)
