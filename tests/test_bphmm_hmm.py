"""Forward filtering / backward sampling against brute-force enumeration of every z sequence.

Statistical tests: each χ² test has a false-alarm rate of 1e-3 (p-value threshold) under a
correct sampler; there are two, so the file's false-alarm budget is 2e-3. The seeds are
fixed (documented per test) and were not tuned.
"""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from scipy.special import logsumexp

from npbrs.bphmm import (
    PADDING_STATE,
    backward_sample,
    ffbs,
    ffbs_batch,
    forward_filter,
    forward_filter_batch,
    segment_counts,
)
from npbrs.errors import InputError

MAX_STATES = 4
NUM_TIMESTEPS = 5
INACTIVE_SLOT = 2
P_VALUE_THRESHOLD = 1e-3
NUM_DRAWS = 200_000

# One compiled sampler of many independent draws for every test (compiling is the slow
# part on CPU; the length is a traced argument, so all tests share this one program).
draw_many = jax.jit(jax.vmap(ffbs, in_axes=(0, None, None, None, None, None)))


def many_keys(seed):
    return jax.random.split(jax.random.key(seed), NUM_DRAWS)


def random_problem(seed, active=None):
    """A random HMM on K_max = 4 slots; entries touching inactive slots are garbage (NaN/±inf)."""
    rng = np.random.default_rng(seed)
    if active is None:
        active = np.ones(MAX_STATES, bool)
        active[INACTIVE_SLOT] = False
    active_states = np.flatnonzero(active)
    log_likelihoods = rng.normal(scale=1.5, size=(NUM_TIMESTEPS, MAX_STATES))
    log_likelihoods[:, ~active] = np.nan
    log_likelihoods[0, ~active] = np.inf
    log_transition = np.full((MAX_STATES, MAX_STATES), np.nan)
    for j in active_states:
        log_transition[j, active_states] = np.log(rng.dirichlet(np.ones(active_states.size)))
    log_transition[~active, 0] = np.inf
    log_initial = np.full(MAX_STATES, np.nan)
    log_initial[active_states] = np.log(rng.dirichlet(np.ones(active_states.size)))
    return log_likelihoods, log_transition, log_initial, active


def enumerate_posterior(log_likelihoods, log_transition, log_initial, active, length):
    """All sequences over the active states of the first ``length`` steps and their log joints."""
    sequences = np.array(list(itertools.product(np.flatnonzero(active), repeat=length)))
    log_joint = log_initial[sequences[:, 0]] + log_likelihoods[0, sequences[:, 0]]
    for t in range(1, length):
        log_joint = log_joint + log_transition[sequences[:, t - 1], sequences[:, t]]
        log_joint = log_joint + log_likelihoods[t, sequences[:, t]]
    return sequences, log_joint


def enumerated_filter(problem, length):
    """log p(a_{0:length-1}) and log p(z_t = k | a_{0:t}) for t < length, by enumeration."""
    log_likelihoods, log_transition, log_initial, active = problem
    filtered = np.full((length, MAX_STATES), -np.inf)
    for t in range(length):
        sequences, log_joint = enumerate_posterior(*problem, t + 1)
        for k in np.flatnonzero(active):
            filtered[t, k] = logsumexp(log_joint[sequences[:, t] == k]) - logsumexp(log_joint)
    _, log_joint = enumerate_posterior(*problem, length)
    return logsumexp(log_joint), filtered


def pooled_chi_square_p_value(observed, expected_probabilities, minimum_expected=5.0):
    """χ² goodness-of-fit p-value; cells with expected count < 5 are pooled into one cell."""
    observed = np.asarray(observed, float)
    expected = np.asarray(expected_probabilities, float) * observed.sum()
    small = expected < minimum_expected
    observed_cells = np.append(observed[~small], observed[small].sum())
    expected_cells = np.append(expected[~small], expected[small].sum())
    keep = expected_cells > 0
    expected_cells = expected_cells[keep] * observed_cells.sum() / expected_cells[keep].sum()
    return stats.chisquare(observed_cells[keep], expected_cells).pvalue


@pytest.mark.exact
@pytest.mark.parametrize("length", [NUM_TIMESTEPS, 3, 1])
def test_forward_filter_matches_enumeration(length):
    problem = random_problem(seed=0)
    log_likelihoods = problem[0].copy()
    log_likelihoods[length:] = np.nan  # padding must never be read
    expected_log_marginal, expected_filtered = enumerated_filter(problem, length)
    with jax.enable_x64(True):
        result = forward_filter(log_likelihoods, *problem[1:], length=length)
        log_marginal = float(result.log_marginal_likelihood)
        filtered = np.asarray(result.filtered_log_probs)
    assert filtered.dtype == np.float64
    np.testing.assert_allclose(log_marginal, expected_log_marginal, rtol=1e-12)
    np.testing.assert_allclose(filtered[:length], expected_filtered, rtol=1e-10, atol=1e-12)
    assert np.all(filtered[:, INACTIVE_SLOT] == -np.inf)
    # Padded rows repeat the last real filter.
    np.testing.assert_array_equal(
        filtered[length:], np.broadcast_to(filtered[length - 1], filtered[length:].shape)
    )


@pytest.mark.exact
def test_forward_filter_with_impossible_entry_matches_enumeration():
    problem = random_problem(seed=1)
    problem[0][2, 0] = -np.inf  # skill 0 (active) cannot emit a_2
    problem[0][4, 3] = -np.inf
    expected_log_marginal, expected_filtered = enumerated_filter(problem, NUM_TIMESTEPS)
    with jax.enable_x64(True):
        result = forward_filter(*problem)
        filtered = np.asarray(result.filtered_log_probs)
        np.testing.assert_allclose(
            float(result.log_marginal_likelihood), expected_log_marginal, rtol=1e-12
        )
    assert not np.any(np.isnan(filtered))
    assert filtered[2, 0] == -np.inf and filtered[4, 3] == -np.inf
    finite = np.isfinite(expected_filtered)
    np.testing.assert_array_equal(np.isfinite(filtered), finite)
    np.testing.assert_allclose(filtered[finite], expected_filtered[finite], rtol=1e-10)


@pytest.mark.exact
def test_float32_matches_float64():
    problem = random_problem(seed=2)
    result32 = forward_filter(*[jnp.asarray(a, jnp.float32) for a in problem[:3]], problem[3])
    with jax.enable_x64(True):
        result64 = forward_filter(*problem)
        expected = float(result64.log_marginal_likelihood)
        expected_filtered = np.asarray(result64.filtered_log_probs)
    assert result32.filtered_log_probs.dtype == jnp.float32
    np.testing.assert_allclose(float(result32.log_marginal_likelihood), expected, rtol=1e-5)
    np.testing.assert_allclose(result32.filtered_log_probs, expected_filtered, rtol=1e-4)


@pytest.mark.exact
def test_impossible_step_gives_minus_infinity_and_no_nan():
    log_likelihoods, log_transition, log_initial, active = random_problem(seed=3)
    log_likelihoods[3, active] = -np.inf  # every active skill is impossible at t = 3
    draws = draw_many(many_keys(3), log_likelihoods, log_transition, log_initial, active, 4)
    assert np.all(np.asarray(draws.log_marginal_likelihood) == -np.inf)
    states = np.asarray(draws.states)
    assert np.all(np.isin(states[:, :4], np.flatnonzero(active)))
    assert np.all(states[:, 4] == PADDING_STATE)
    filtered = forward_filter(log_likelihoods, log_transition, log_initial, active)
    assert not np.any(np.isnan(np.asarray(filtered.filtered_log_probs)))


@pytest.mark.exact
def test_impossible_transition_into_next_state_falls_back_without_nan():
    log_likelihoods, log_transition, log_initial, active = random_problem(seed=4)
    log_transition[0, 1] = log_transition[1, 1] = log_transition[3, 1] = -np.inf
    log_likelihoods[2, [0, 3]] = -np.inf  # only skill 1 can emit a_2, and it is unreachable
    filter_result = forward_filter(log_likelihoods, log_transition, log_initial, active)
    assert float(filter_result.log_marginal_likelihood) == -np.inf
    assert not np.any(np.isnan(np.asarray(filter_result.filtered_log_probs)))
    for seed in range(5):
        states = backward_sample(
            jax.random.key(seed), filter_result.filtered_log_probs, log_transition, active
        )
        assert np.all(np.isin(np.asarray(states), np.flatnonzero(active)))
    draws = draw_many(many_keys(4), log_likelihoods, log_transition, log_initial, active, 5)
    assert np.all(np.isin(np.asarray(draws.states), np.flatnonzero(active)))


@pytest.mark.exact
def test_length_zero_and_no_active_slot():
    log_likelihoods, log_transition, log_initial, active = random_problem(seed=5)
    draw = ffbs(jax.random.key(5), log_likelihoods, log_transition, log_initial, active, 0)
    assert float(draw.log_marginal_likelihood) == 0.0
    assert np.all(np.asarray(draw.states) == PADDING_STATE)
    none_active = np.zeros(MAX_STATES, bool)
    draw = ffbs(jax.random.key(6), log_likelihoods, log_transition, log_initial, none_active)
    assert float(draw.log_marginal_likelihood) == -np.inf
    assert np.all(np.asarray(draw.states) == PADDING_STATE)
    filtered = forward_filter(log_likelihoods, log_transition, log_initial, none_active)
    assert not np.any(np.isnan(np.asarray(filtered.filtered_log_probs)))


@pytest.mark.exact
@pytest.mark.parametrize(
    ("length", "impossible"), [(NUM_TIMESTEPS, False), (4, True)], ids=["full", "padded-inf"]
)
def test_ffbs_draw_frequencies_match_exact_posterior(length, impossible):
    """χ² over all 3^length sequences; p-value threshold 1e-3 (false-alarm rate 1e-3 each).

    Seeds (10 for the problem, 11 for the draws) and NUM_DRAWS fixed in advance, not tuned.
    """
    problem = random_problem(seed=10)
    if impossible:
        problem[0][1, 1] = -np.inf
    sequences, log_joint = enumerate_posterior(*problem, length)
    posterior = np.exp(log_joint - logsumexp(log_joint))
    draws = draw_many(many_keys(11), *problem, length)
    states = np.asarray(draws.states)
    assert np.all(states[:, length:] == PADDING_STATE)
    active_states = np.flatnonzero(problem[3])
    position = np.searchsorted(active_states, states[:, :length])
    assert np.all(active_states[position] == states[:, :length])
    index = position @ (active_states.size ** np.arange(length - 1, -1, -1))
    observed = np.bincount(index, minlength=sequences.shape[0])
    assert np.all(observed[posterior == 0] == 0)  # impossible sequences are never drawn
    p_value = pooled_chi_square_p_value(observed, posterior)
    assert p_value > P_VALUE_THRESHOLD, p_value


@pytest.mark.exact
def test_batched_helpers_match_single_trajectory_calls():
    actives = np.array([[1, 1, 0, 1], [1, 0, 0, 0], [0, 1, 1, 1]], bool)
    problems = [random_problem(20 + i, actives[i]) for i in range(3)]
    stacked = [np.stack([p[j] for p in problems]) for j in range(4)]
    lengths = np.array([5, 2, 4])
    batch = forward_filter_batch(*stacked, lengths)
    key = jax.random.key(23)
    batch_draw = ffbs_batch(key, *stacked, lengths)
    for i, problem in enumerate(problems):
        single = forward_filter(*problem, length=lengths[i])
        # float32, and XLA may round a batch of 3 and a batch of 1 differently by an ulp
        np.testing.assert_allclose(
            batch.log_marginal_likelihood[i], single.log_marginal_likelihood, rtol=1e-6
        )
        np.testing.assert_allclose(
            batch.filtered_log_probs[i], single.filtered_log_probs, rtol=1e-6
        )
        single_draw = ffbs(jax.random.split(key, 3)[i], *problem, lengths[i])
        np.testing.assert_array_equal(batch_draw.states[i], single_draw.states)
    np.testing.assert_allclose(batch_draw.log_marginal_likelihood, batch.log_marginal_likelihood)
    unbatched = forward_filter_batch(*stacked)
    np.testing.assert_allclose(
        unbatched.log_marginal_likelihood[0],
        forward_filter(*problems[0]).log_marginal_likelihood,
        rtol=1e-6,
    )


@pytest.mark.exact
def test_segment_counts_match_loop():
    rng = np.random.default_rng(30)
    for length in (0, 1, 4, 7):
        states = rng.integers(0, MAX_STATES, size=7).astype(np.int32)
        states[length:] = rng.choice([PADDING_STATE, 0, 3], size=7 - length)  # ignored
        expected = np.zeros((MAX_STATES, MAX_STATES), int)
        for t in range(length - 1):
            expected[states[t], states[t + 1]] += 1
        counts = segment_counts(states, length, MAX_STATES)
        np.testing.assert_array_equal(counts.transition_counts, expected)
        assert counts.transition_counts.dtype == jnp.int32
        assert int(counts.initial_state) == (states[0] if length > 0 else PADDING_STATE)
    batched = jax.vmap(segment_counts, in_axes=(0, 0, None))(
        jnp.zeros((2, 3), jnp.int32), jnp.array([3, 1]), MAX_STATES
    )
    np.testing.assert_array_equal(batched.transition_counts[:, 0, 0], [2, 0])


@pytest.mark.exact
def test_bad_inputs_raise_input_error():
    log_likelihoods, log_transition, log_initial, active = random_problem(seed=40)
    with pytest.raises(InputError, match="log_transition must have shape"):
        forward_filter(log_likelihoods, log_transition[:3], log_initial, active)
    with pytest.raises(InputError, match="boolean mask"):
        forward_filter(log_likelihoods, log_transition, log_initial, active.astype(int))
    with pytest.raises(InputError, match="log_likelihoods must have 2 dimensions"):
        forward_filter(log_likelihoods[0], log_transition, log_initial, active)
    with pytest.raises(InputError, match="length must be an integer"):
        forward_filter(log_likelihoods, log_transition, log_initial, active, 2.5)
    with pytest.raises(InputError, match="lengths must be integers"):
        forward_filter_batch(
            log_likelihoods[None],
            log_transition[None],
            log_initial[None],
            active[None],
            np.array([1, 2]),
        )
