"""The pieces of `npbrs_model` beyond the sampler's log joint, checked exactly by enumeration
on tiny problems:
- the per-trajectory log-likelihood log p(a_i | s_i, f_i, eta_i, w) (modes summed out)
  against a brute-force sum over every mode sequence, with an inactive slot, a one-skill
  row and unequal lengths;
- `ModePosterior`: exp(log_prob) sums to 1 over all mode sequences, and equals the
  enumerated posterior p(z | a) ∝ p(z | f, eta) p(a | s, z, w);
- `Demonstrations` (the predictive rollouts): exp(log_prob) sums to 1 over all rollouts of
  a stochastic MDP, and its samples follow it (χ², false alarm 1e-3 per test).
"""

from __future__ import annotations

import itertools
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.scipy.special import logsumexp as jax_logsumexp
from scipy.special import logsumexp

from npbrs.bphmm.likelihood import trajectory_log_likelihoods
from npbrs.bphmm.model import Demonstrations, ModePosterior
from npbrs.envs import TabularMDP
from test_bphmm_hmm import pooled_chi_square_p_value

pytestmark = pytest.mark.exact

FALSE_ALARM = 1e-3


# ------------------------------------------------------------------------------------------
# Exact: the log-likelihood, the mode posterior, the rollouts.

S, A, K, T = 3, 2, 3, 3
FEATURES = np.array([[1, 1, 0], [1, 0, 1], [0, 1, 0]], bool)  # slot 2 unused by row 0, ...
LENGTHS = np.array([3, 2, 3], np.int32)


def tiny_problem(seed=0):
    rng = np.random.default_rng(seed)
    table = rng.normal(size=(S, A, K))
    table = table - logsumexp(table, axis=1, keepdims=True)  # log pi_k(a | s)
    states = rng.integers(0, S, size=(len(FEATURES), T + 1))
    actions = rng.integers(0, A, size=(len(FEATURES), T))
    eta = rng.gamma(1.5, size=(len(FEATURES), K, K))
    data = types.SimpleNamespace(
        states=jnp.asarray(states, jnp.int32),
        actions=jnp.asarray(actions, jnp.int32),
        lengths=jnp.asarray(LENGTHS),
    )
    return table.astype(np.float32), data, eta.astype(np.float32)


def enumerated_log_joints(table, data, eta, i):
    """{z (tuple of the first length steps): log p(z | f_i, eta_i) + log p(a_i | s_i, z)}."""
    active = np.flatnonzero(FEATURES[i])
    pi = eta[i][np.ix_(active, active)]
    pi = pi / pi.sum(axis=1, keepdims=True)
    index = {k: j for j, k in enumerate(active)}
    states, actions = np.asarray(data.states[i]), np.asarray(data.actions[i])
    out = {}
    for z in itertools.product(active, repeat=int(LENGTHS[i])):
        value = -np.log(len(active))
        value += sum(np.log(pi[index[a], index[b]]) for a, b in itertools.pairwise(z))
        value += sum(table[states[t], actions[t], z[t]] for t in range(len(z)))
        out[z] = value
    return out


def test_trajectory_log_likelihood_equals_brute_force_sum():
    for seed in range(3):
        table, data, eta = tiny_problem(seed)
        got = np.asarray(
            trajectory_log_likelihoods(
                jnp.asarray(table), data, jnp.asarray(FEATURES), jnp.asarray(eta)
            )
        )
        expected = [
            logsumexp(list(enumerated_log_joints(table, data, eta, i).values()))
            for i in range(len(FEATURES))
        ]
        np.testing.assert_allclose(got, expected, rtol=1e-5)


def test_mode_posterior_is_the_enumerated_posterior():
    table, data, eta = tiny_problem(1)
    marginals = trajectory_log_likelihoods(
        jnp.asarray(table), data, jnp.asarray(FEATURES), jnp.asarray(eta)
    )
    steps = jnp.asarray(table)[data.states[:, :-1], data.actions]
    for i in range(len(FEATURES)):
        joints = enumerated_log_joints(table, data, eta, i)
        norm = logsumexp(list(joints.values()))
        row = slice(i, i + 1)
        posterior = ModePosterior(steps[row], FEATURES[row], eta[row], LENGTHS[row], marginals[row])
        values = np.full((len(joints), 1, T), -1, np.int32)
        for j, z in enumerate(joints):
            values[j, 0, : len(z)] = z
        log_probs = np.asarray(jax.vmap(posterior.log_prob)(jnp.asarray(values)))
        np.testing.assert_allclose(log_probs, np.array(list(joints.values())) - norm, atol=2e-5)
        assert float(jax_logsumexp(log_probs)) == pytest.approx(0.0, abs=2e-5)
        # its FFBS draws follow it
        draws = np.asarray(posterior.sample(jax.random.key(i), (20000,)))[:, 0]
        index = {z: j for j, z in enumerate(joints)}
        counts = np.bincount([index[tuple(d[: LENGTHS[i]])] for d in draws], minlength=len(joints))
        if len(joints) == 1:  # a one-skill row has one mode sequence
            assert counts[0] == len(draws)
        else:
            assert pooled_chi_square_p_value(counts, np.exp(log_probs)) > FALSE_ALARM


def stochastic_mdp():
    next_states = np.array([[[1, 2], [0, 2]], [[2, 0], [1, 1]], [[0, 1], [2, 0]]], np.int32)
    next_probs = np.array(
        [[[0.7, 0.3], [0.4, 0.6]], [[0.9, 0.1], [0.5, 0.5]], [[0.2, 0.8], [1.0, 0.0]]], np.float32
    )
    return TabularMDP.create(
        next_states, next_probs, 0.0, np.zeros(S, bool), np.ones(S) / S, max_steps=10
    )


def test_demonstrations_normalise_and_sample_their_density():
    mdp = stochastic_mdp()
    table, _, _ = tiny_problem(2)
    modes = np.array([[0, 2], [1, -1]], np.int32)  # a second trajectory of length 1
    starts = np.array([1, 2], np.int32)
    rollouts = Demonstrations(table, mdp.next_states, mdp.next_probs, starts, modes)
    values, cells = [], []
    for a0, s1, a1, s2, b0, t1 in itertools.product(
        range(A), range(S), range(A), range(S), range(A), range(S)
    ):
        first = [[starts[0], a0], [s1, a1], [s2, -1]]
        second = [[starts[1], b0], [t1, -1], [-1, -1]]
        values.append([first, second])
        cells.append((a0, s1, a1, s2, b0, t1))
    log_probs = np.asarray(
        jax.vmap(lambda v: jnp.sum(rollouts.log_prob(v)))(jnp.asarray(values, jnp.int32))
    )
    assert float(logsumexp(log_probs)) == pytest.approx(0.0, abs=1e-5)
    # a value that does not start at the given start state has probability 0
    moved = np.array(values[0]).copy()
    moved[0, 0, 0] = 0
    assert np.isneginf(np.asarray(rollouts.log_prob(jnp.asarray(moved)))[0])
    draws = np.asarray(rollouts.sample(jax.random.key(0), (20000,)))
    index = {c: j for j, c in enumerate(cells)}
    counts = np.bincount(
        [
            index[(d[0, 0, 1], d[0, 1, 0], d[0, 1, 1], d[0, 2, 0], d[1, 0, 1], d[1, 1, 0])]
            for d in draws
        ],
        minlength=len(cells),
    )
    assert pooled_chi_square_p_value(counts, np.exp(log_probs)) > FALSE_ALARM
    assert np.all(draws[:, 1, 2] == -1) and np.all(draws[:, :, -1, 1] == -1)  # padding
