"""Hidden-Markov-model inference for trajectories: forward filtering, backward sampling.

The hidden state z_t ∈ {0, …, K−1} is the skill active at time t; K is the padded number of
skill slots (``K_max``) and a boolean mask ``active[K]`` says which slots belong to the
trajectory's feature row f_i. The model for one trajectory of ``length`` real steps is

    p(z_0 = k)               = initial[k]                 (0 unless active[k])
    p(z_t = k | z_{t−1} = j) = transition[j, k]           (0 unless active[j] and active[k])
    log p(a_t | z_t = k)     = log_likelihoods[t, k]      (the emission cache)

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
  likelihood is −inf and the filtered probabilities from that step on are 0 (log −inf);
  backward sampling then falls back to uniform over the active slots (likewise when no
  state can reach z_{t+1}), so that draws stay valid active states and nothing is NaN.
  Finite inputs never hit the fallback.
- Padded steps of a draw hold ``PADDING_STATE = -1``. ``jax.nn.one_hot(-1, K)`` is the
  zero vector, so one-hot statistics of a draw ignore padding without extra masking. A
  trajectory with no active slot gets ``PADDING_STATE`` everywhere.

**Two layers.** The sampler's moves call the *batch-last core*: every array carries the
batch of B trajectories as its last axis (emission weights float[T, K, B], transition
probabilities float[K, K, B]), and the K x K matrix-vector product of each step is written
out as K vector updates. On the CPU that layout is what makes the recursion fast (about
ten times a ``jax.vmap`` over trajectories of a [K] @ [K, K] product, and a hundred times a
reduction over a middle or leading axis, which XLA evaluates element by element). The
public single-trajectory functions (`forward_filter`, `backward_sample`, `ffbs`) and their
batched forms (`forward_filter_batch`, `ffbs_batch`) validate their inputs and call the
same core, so the tests against enumeration check the code the sampler runs.

The recursion is the scaled forward algorithm: probabilities renormalised at every step,
the emissions shifted by their largest active entry before exponentiating (the shift is
added back to the log normaliser). Backward sampling draws each z_t by inverting the
cumulative weights with one uniform per step.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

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
    "emission_weights",
    "mask_weights",
    "transition_probabilities",
    "initial_probabilities",
    "scaled_forward",
    "sample_backward",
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


# --------------------------------------------------------------------------------------------
# The batch-last core.


def _float_dtype(*arrays):
    dtype = jnp.result_type(*arrays)
    return dtype if jnp.issubdtype(dtype, jnp.floating) else jnp.result_type(float)


def _uniform_over_active(active, dtype):
    """Probabilities of the uniform distribution over the active slots (axis 0); all 0 if
    none is active."""
    count = jnp.sum(active, axis=0)
    return jnp.where(active, 1.0 / jnp.maximum(count, 1).astype(dtype), jnp.zeros((), dtype))


def transition_probabilities(log_transition: jax.Array, active: jax.Array) -> jax.Array:
    """float[K, K, B] transition probabilities from log_transition float[K, K, B]: entries
    that involve an inactive slot (active bool[K, B]) are 0 whatever they held."""
    both = active[:, None, :] & active[None, :, :]
    return jnp.where(both, jnp.exp(jnp.where(both, log_transition, 0.0)), 0.0)


def initial_probabilities(log_initial: jax.Array, active: jax.Array) -> jax.Array:
    """float[K, B] from log_initial float[K, B], 0 on the inactive slots."""
    return jnp.where(active, jnp.exp(jnp.where(active, log_initial, 0.0)), 0.0)


def emission_weights(
    log_likelihoods: jax.Array,
    active: jax.Array,
    lengths: jax.Array,
    shift_slots: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """(weights float[T, K, B], shift float[T, B]): the emission probabilities of the
    recursion, p(a_t | z_t = k) = weights[t, k] exp(shift[t]) for active k, 0 for inactive,
    from log-likelihoods float[T, B, K] (the layout a gather of rows of the emission table
    produces: the maximum over slots is then a reduction over the minor axis, and the
    transposition to the recursion's layout is fused into the exponentials), ``active``
    bool[K, B] and ``lengths`` int[B].

    ``shift`` is the largest entry of each step over ``shift_slots`` (bool[K, B]; default the
    active slots), 0 where all of those are −inf. A caller that evaluates several active
    sets on the same steps (the flips' rounds) computes the exponentials once with
    ``shift_slots`` all true and masks them per set (`mask_weights`): float32 then reads an
    active probability below e^-87 times the step's best slot as 0.

    Padded steps (t >= lengths) get weight 1 on every active slot and shift 0: a step that
    emits nothing, so the recursion's normaliser there is exactly 1 and it needs no mask.
    """
    slots = active if shift_slots is None else shift_slots
    masked = jnp.where(slots.T[None], log_likelihoods, -jnp.inf)  # [T, B, K]
    peak = jnp.max(masked, axis=-1)
    real = jnp.arange(log_likelihoods.shape[0])[:, None] < lengths[None, :]
    shift = jnp.where(jnp.isfinite(peak) & real, peak, 0.0)
    weights = jnp.where(real[..., None], jnp.exp(masked - shift[..., None]), 1.0)
    return mask_weights(jnp.transpose(weights, (0, 2, 1)), active), shift


def mask_weights(weights: jax.Array, active: jax.Array) -> jax.Array:
    """``weights`` float[T, K, B] with the slots outside ``active`` bool[K, B] set to 0."""
    return jnp.where(active[None], weights, 0.0)


def _push(filtered, transition):
    """sum_j filtered[j] transition[j, :], batch-last: float[K, B] x float[K, K, B]."""
    out = filtered[0][None] * transition[0]
    for j in range(1, transition.shape[0]):
        out = out + filtered[j][None] * transition[j]
    return out


def _sum_slots(x):
    """Sum over the leading (slot) axis of float[K, B] (fast on the CPU for 2-d arrays; a
    3-d reduction over a leading or middle axis is not, hence `_push` is written out)."""
    return jnp.sum(x, axis=0)


def _normalise(joint):
    """(joint / total, log total) over the slot axis; zeros and −inf when the total is 0."""
    total = _sum_slots(joint)
    inverse = jnp.where(total > 0, 1.0 / total, 0.0)
    return joint * inverse[None], jnp.log(total)


def scaled_forward(
    weights: jax.Array,
    shift: jax.Array,
    transition: jax.Array,
    initial: jax.Array,
    keep_filtered: bool = True,
) -> tuple[jax.Array, jax.Array | None]:
    """The forward recursion over a batch: log marginals and, optionally, the filter.

    Args:
        weights, shift: from `emission_weights` (float[T, K, B], float[T, B]).
        transition: float[K, K, B] (`transition_probabilities`), rows normalised over the
            active slots; initial: float[K, B] (`initial_probabilities`).
        keep_filtered: also return the filter (the memory of T x K x B floats).

    Returns:
        (log_marginal float[B], filtered float[T, K, B] or None): filtered probabilities
        p(z_t | a_{0:t}) at the real steps (padded steps hold the prediction pushed on).
        Once a step is impossible (every active emission 0) the log marginal is −inf and
        the filter is 0 from there on.
    """
    first, log_first = _normalise(initial * weights[0])

    def step(previous, weights_t):
        filtered, log_normalizer = _normalise(_push(previous, transition) * weights_t)
        return filtered, (filtered if keep_filtered else None, log_normalizer)

    _, (filtered, log_normalizers) = jax.lax.scan(step, first, weights[1:])
    log_marginal = log_first + jnp.sum(log_normalizers, axis=0) + jnp.sum(shift, axis=0)
    if keep_filtered:
        filtered = jnp.concatenate([first[None], filtered])
    return log_marginal, filtered


def sample_backward(
    uniforms: jax.Array,
    filtered: jax.Array,
    transition: jax.Array,
    active: jax.Array,
    lengths: jax.Array,
) -> jax.Array:
    """Draw z from p(z | a) given the filter: int32[T, B] (``PADDING_STATE`` for t ≥ length).

    z_{length−1} ~ filtered_{length−1}; for t < length − 1,
    p(z_t = j | z_{t+1}, a) ∝ filtered_t[j] · transition[j, z_{t+1}]; each draw inverts the
    cumulative weights at ``uniforms[t]`` (float[T, B] in [0, 1)). Where the weights are all
    0 (observations of probability 0: z_{t+1} unreachable, or an impossible step), the draw
    falls back to the filter, then to uniform over the active slots.

    ``filtered`` float[T, K, B] (`scaled_forward`), ``transition`` float[K, K, B],
    ``active`` bool[K, B], ``lengths`` int[B].
    """
    dtype = filtered.dtype
    num_slots = filtered.shape[1]
    uniform = _uniform_over_active(active, dtype)

    def step(next_state, inputs):
        t, uniform_t, filtered_t = inputs
        into_next = transition[:, 0]
        for k in range(1, num_slots):  # column z_{t+1} of the transition, trajectory-wise
            into_next = jnp.where(next_state[None] == k, transition[:, k], into_next)
        weights = jnp.where(t == lengths - 1, filtered_t, filtered_t * into_next)
        total = _sum_slots(weights)
        weights = jnp.where(total[None] > 0, weights, filtered_t)
        total = _sum_slots(weights)
        weights = jnp.where(total[None] > 0, weights, uniform)
        threshold = uniform_t * _sum_slots(weights)
        # drawn = #{k : weights[0] + ... + weights[k] <= threshold}, written out over k (a
        # cumulative sum over the leading axis is slow on the CPU); should rounding put the
        # threshold on the total, the last slot of positive weight.
        cumulative = weights[0]
        drawn = (cumulative <= threshold).astype(jnp.int32)
        last = jnp.zeros(threshold.shape, jnp.int32)
        for k in range(1, num_slots):
            cumulative = cumulative + weights[k]
            drawn = drawn + (cumulative <= threshold)
            last = jnp.where(weights[k] > 0, k, last)
        state = jnp.where(t < lengths, jnp.minimum(drawn, last), PADDING_STATE)
        return state, state

    start = jnp.full(filtered.shape[2], PADDING_STATE, jnp.int32)
    steps = jnp.arange(filtered.shape[0])
    _, states = jax.lax.scan(step, start, (steps, uniforms, filtered), reverse=True)
    return jnp.where(jnp.any(active, axis=0)[None], states, PADDING_STATE)


# --------------------------------------------------------------------------------------------
# Input checks and the public functions.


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


def _resolve_length(length, num_timesteps):
    if length is None:
        return jnp.asarray(num_timesteps, jnp.int32)
    length = jnp.asarray(length)
    if length.ndim != 0 or not jnp.issubdtype(length.dtype, jnp.integer):
        raise InputError(
            f"length must be an integer scalar, got dtype {length.dtype} and shape {length.shape}"
        )
    return jnp.clip(length.astype(jnp.int32), 0, num_timesteps)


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


def _batch_last(log_likelihoods, log_transition, log_initial, active, lengths):
    """[N, T, K], [N, K, K], [N, K], [N, K] -> the core's probabilities, batch last."""
    dtype = _float_dtype(log_likelihoods, log_transition, log_initial)
    active_bl = active.T
    weights, shift = emission_weights(
        jnp.transpose(log_likelihoods.astype(dtype), (1, 0, 2)), active_bl, lengths
    )
    transition = transition_probabilities(
        jnp.transpose(log_transition.astype(dtype), (1, 2, 0)), active_bl
    )
    initial = initial_probabilities(log_initial.astype(dtype).T, active_bl)
    return weights, shift, transition, initial, active_bl


def _log_filtered(filtered, active_bl, initial, lengths):
    """The public filter: [T, K, B] probabilities -> [B, T, K] log-probabilities, −inf on
    inactive slots, padded steps repeating the last real one (``initial`` at length 0)."""
    steps = jnp.arange(filtered.shape[0])[:, None]
    last = jnp.take_along_axis(filtered, jnp.maximum(lengths - 1, 0)[None, None], axis=0)
    last = jnp.where(lengths[None] > 0, last, initial[None])
    filtered = jnp.where((steps < lengths[None])[:, None], filtered, last)
    log = jnp.where(
        active_bl[None] & (filtered > 0), jnp.log(jnp.where(filtered > 0, filtered, 1.0)), -jnp.inf
    )
    return jnp.transpose(log, (2, 0, 1))


@jax.jit
def _filter_batch(log_likelihoods, log_transition, log_initial, active, lengths):
    weights, shift, transition, initial, active_bl = _batch_last(
        log_likelihoods, log_transition, log_initial, active, lengths
    )
    log_marginal, filtered = scaled_forward(weights, shift, transition, initial)
    return FilterResult(log_marginal, _log_filtered(filtered, active_bl, initial, lengths))


def _uniforms(keys, num_timesteps, dtype):
    """float[T, B]: trajectory b's uniforms from its own key (so a batch draws what the
    single-trajectory calls with the same keys draw)."""
    return jax.vmap(lambda key: jax.random.uniform(key, (num_timesteps,), dtype))(keys).T


@jax.jit
def _sample_batch(keys, filtered_log_probs, log_transition, active, lengths):
    dtype = _float_dtype(filtered_log_probs, log_transition)
    active_bl = active.T
    filtered = jnp.transpose(
        jnp.where(active[:, None, :], jnp.exp(filtered_log_probs.astype(dtype)), 0.0), (1, 2, 0)
    )
    transition = transition_probabilities(
        jnp.transpose(log_transition.astype(dtype), (1, 2, 0)), active_bl
    )
    uniforms = _uniforms(keys, filtered.shape[0], dtype)
    return sample_backward(uniforms, filtered, transition, active_bl, lengths).T


@jax.jit
def _ffbs_batch(keys, log_likelihoods, log_transition, log_initial, active, lengths):
    weights, shift, transition, initial, active_bl = _batch_last(
        log_likelihoods, log_transition, log_initial, active, lengths
    )
    log_marginal, filtered = scaled_forward(weights, shift, transition, initial)
    uniforms = _uniforms(keys, weights.shape[0], weights.dtype)
    states = sample_backward(uniforms, filtered, transition, active_bl, lengths)
    return PosteriorSample(states.T, log_marginal)


def forward_filter(
    log_likelihoods: jax.Array,
    log_transition: jax.Array,
    log_initial: jax.Array,
    active: jax.Array,
    length: jax.Array | int | None = None,
) -> FilterResult:
    """Forward algorithm for one (possibly padded) trajectory.

    With predicted_0 = log_initial and, for t ≥ 1,
    predicted_t[k] = logsumexp_j(filtered_{t−1}[j] + log_transition[j, k]):

        c_t           = logsumexp_k(predicted_t[k] + log_likelihoods[t, k])
        filtered_t[k] = predicted_t[k] + log_likelihoods[t, k] − c_t
        log p(a_{0:length−1}) = Σ_{t < length} c_t

    (computed on rescaled probabilities, see the module docstring).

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
    result = _filter_batch(*(x[None] for x in arrays), length[None])
    return FilterResult(result.log_marginal_likelihood[0], result.filtered_log_probs[0])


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
    return _sample_batch(
        key[None], arrays[0][None], arrays[1][None], arrays[3][None], length[None]
    )[0]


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
    arrays = _check_shapes(log_likelihoods, log_transition, log_initial, active, batch_rank=0)
    length = _resolve_length(length, arrays[0].shape[0])
    draw = _ffbs_batch(key[None], *(x[None] for x in arrays), length[None])
    return PosteriorSample(draw.states[0], draw.log_marginal_likelihood[0])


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
    arrays, lengths = _check_batch(log_likelihoods, log_transition, log_initial, active, lengths)
    return _filter_batch(*arrays, lengths)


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
    arrays, lengths = _check_batch(log_likelihoods, log_transition, log_initial, active, lengths)
    return _ffbs_batch(jax.random.split(key, arrays[0].shape[0]), *arrays, lengths)


def _check_batch(log_likelihoods, log_transition, log_initial, active, lengths):
    """The batched inputs checked (`_check_shapes`), and their lengths int[N] (T each when
    ``lengths`` is None)."""
    arrays = _check_shapes(log_likelihoods, log_transition, log_initial, active, batch_rank=1)
    num_trajectories, num_timesteps, _ = arrays[0].shape
    return arrays, _resolve_lengths(lengths, num_trajectories, num_timesteps)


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
