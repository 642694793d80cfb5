"""With no information in the data, the sweep samples the prior of F exactly.

Flat emissions (``reward_features`` all zeros, so every skill's policy is uniform and the
actions carry no information), fixed rewards, fixed hyperparameters and prior birth
proposals: the target of the chain is the prior, i.e. the slot-labelled two-parameter IBP
restricted to K⁺ <= K_max and to F with every row non-empty (z_i0 ~ Uniform(f_i) gives an
empty row probability 0).

(a) **Unique skills.** ibp.py derives: given the other rows and row i's shared entries, the
number u_i of skills unique to trajectory i is Poisson(λ), λ = γc/(c + N − 1), truncated to
u_i <= K_max − K⁺₀ (K⁺₀ = K⁺ − u_i, the active slots without row i's unique ones), and to
u_i >= 1 when row i has no shared skill (non-empty rows). The test is a χ² test of that
conditional law: draws are grouped by (K⁺₀, has-shared) and each group's counts compared
with its truncated Poisson(λ).
(b) **K⁺** follows the truncated IBP law, computed by enumerating all 2^(N K_max) matrices.

Sampling design: 2 x 1000 independent chains in one vmapped scan, tested on the state after
the last sweep (independent across chains, so the χ² tests need no thinning). The first
group starts from exact prior draws of (F, η, z) (so every sweep's output is an exact draw
if the sweep is invariant); the second from NPBRS's default start (one global skill), which
tests convergence. 4 tests (K⁺, u_0, u_1, u_2) x 2 groups at p-value threshold 1e-3: a
family-wise false-alarm rate <= 0.8% (Bonferroni).
"""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from scipy.special import gammaln

from npbrs.bphmm import NPBRSConfig, NPBRSData, NPBRSState, ibp_log_prob, initial_state, sweep
from npbrs.bphmm.likelihood import skill_tables
from npbrs.envs import TabularMDP
from npbrs.rl.soft import SoftVIConfig

pytestmark = pytest.mark.exact

N, T, MAX_SKILLS = 3, 2, 4
MASS, CONCENTRATION, ALPHA, KAPPA = 1.5, 2.0, 1.0, 2.0  # c != 1: the rate λ depends on c
RATE = MASS * CONCENTRATION / (CONCENTRATION + N - 1)  # λ
NUM_CHAINS = 1000
NUM_SWEEPS = 20
P_THRESHOLD = 1e-3  # per χ² test; 8 tests -> family-wise false-alarm rate <= 0.8%

CONFIG = NPBRSConfig(
    max_skills=MAX_SKILLS,
    concentration=CONCENTRATION,
    fixed_mass=MASS,
    fixed_alpha=ALPHA,
    fixed_kappa=KAPPA,
    reward_update="fixed",
    birth_proposal="prior",
    soft_vi=SoftVIConfig(discount=0.5, inverse_temperature=1.0, tolerance=1e-6),
)


def flat_data() -> NPBRSData:
    num_states = 3
    next_states = np.zeros((num_states, 2, 1), np.int32)
    next_states[:, 0, 0] = (np.arange(num_states) + 1) % num_states
    next_states[:, 1, 0] = (np.arange(num_states) - 1) % num_states
    mdp = TabularMDP.create(
        next_states,
        np.ones((num_states, 2, 1)),
        0.0,
        np.zeros(num_states, bool),
        np.ones(num_states) / num_states,
        max_steps=10,
    )
    return NPBRSData(
        states=jnp.asarray([[0, 1, 2], [1, 0, 2], [2, 2, 2]], jnp.int32),
        actions=jnp.asarray([[0, 0], [1, 1], [0, 1]], jnp.int32),
        lengths=jnp.full(N, T, jnp.int32),
        frozen=jnp.zeros(N, bool),
        birth_pool=jnp.zeros((1, 1), jnp.float32),
        birth_sets=jnp.zeros((N, 1), jnp.int32),
        mdp=mdp,
        reward_features=jnp.zeros((num_states, 1), jnp.float32),  # flat: uniform policies
    )


def all_feature_matrices():
    """Every bool[N, K_max] with non-empty rows, and its prior probability."""
    bits = np.array(list(itertools.product([False, True], repeat=N * MAX_SKILLS)))
    features = bits.reshape(-1, N, MAX_SKILLS)
    features = features[features.any(axis=2).all(axis=1)]
    log_p = np.asarray(ibp_log_prob(jnp.asarray(features), MASS, CONCENTRATION), np.float64)
    p = np.exp(log_p - log_p.max())
    return features, p / p.sum()


def prior_draws(rng, features):
    """η from its Gamma prior and z | F, η from the Markov prior (flat emissions)."""
    c = features.shape[0]
    eta = rng.gamma(ALPHA + KAPPA * np.eye(MAX_SKILLS), size=(c, N, MAX_SKILLS, MAX_SKILLS))
    modes = np.zeros((c, N, T), np.int32)
    for chain, i in itertools.product(range(c), range(N)):
        idx = np.flatnonzero(features[chain, i])
        z = rng.choice(idx)
        modes[chain, i, 0] = z
        for t in range(1, T):
            weights = eta[chain, i, z, idx]
            z = rng.choice(idx, p=weights / weights.sum())
            modes[chain, i, t] = z
    return np.maximum(eta, np.finfo(np.float32).tiny), modes


@functools.partial(jax.jit, static_argnames=("config", "num_sweeps"))
def final_states(keys, states: NPBRSState, data: NPBRSData, config, num_sweeps: int):
    """F after ``num_sweeps`` sweeps of every chain, and the chains' accepted counts."""

    def one_chain(key, state):
        def body(state, key_sweep):
            state, info = sweep(key_sweep, state, data, config)
            return state, info.accepted

        state, accepted = jax.lax.scan(body, state, jax.random.split(key, num_sweeps))
        return state.features, jnp.sum(accepted, axis=0)

    return jax.vmap(one_chain)(keys, states)


@pytest.fixture(scope="module")
def draws():
    data = flat_data()
    rng = np.random.default_rng(31)
    matrices, probabilities = all_feature_matrices()
    start_f = matrices[rng.choice(len(matrices), size=NUM_CHAINS, p=probabilities)]
    eta, modes = prior_draws(rng, start_f)
    weights = jnp.zeros((MAX_SKILLS, 1), jnp.float32)
    table, values = skill_tables(data, weights, CONFIG)
    c = NUM_CHAINS
    stationary = NPBRSState(
        features=jnp.asarray(start_f),
        transition_weights=jnp.asarray(eta, jnp.float32),
        modes=jnp.asarray(modes),
        reward_weights=jnp.broadcast_to(weights, (c, *weights.shape)),
        log_policies=jnp.broadcast_to(table, (c, *table.shape)),
        soft_values=jnp.broadcast_to(values, (c, *values.shape)),
        mass=jnp.full(c, MASS, jnp.float32),
        alpha=jnp.full(c, ALPHA, jnp.float32),
        kappa=jnp.full(c, KAPPA, jnp.float32),
        log_joint=jnp.zeros(c, jnp.float32),
    )
    start = initial_state(jax.random.key(0), data, CONFIG, reward_weights=weights)
    default = jax.tree.map(lambda x: jnp.broadcast_to(x, (c, *x.shape)), start)
    default = default._replace(transition_weights=stationary.transition_weights)
    both = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), stationary, default)
    keys = jax.random.split(jax.random.key(2), 2 * c)
    features, accepted = final_states(keys, both, data, CONFIG, NUM_SWEEPS)
    return np.asarray(features), np.asarray(accepted), matrices, probabilities


def merged_chi_square(observed, expected):
    """χ² statistic and degrees of freedom of one multinomial group; cells with expected
    count < 5 are merged with their neighbour (towards the mode)."""
    observed, expected = list(observed), list(expected)
    while len(expected) > 1 and min(expected) < 5:
        j = int(np.argmin(expected))
        last = j == len(expected) - 1
        neighbour = j - 1 if last or (j > 0 and expected[j - 1] > expected[j + 1]) else j + 1
        observed[neighbour] += observed.pop(j)
        expected[neighbour] += expected.pop(j)
    statistic = sum((o - e) ** 2 / e for o, e in zip(observed, expected, strict=True))
    return statistic, len(expected) - 1


def truncated_poisson(low, high):
    u = np.arange(low, high + 1)
    log_w = u * np.log(RATE) - gammaln(u + 1.0)
    w = np.exp(log_w - log_w.max())
    return u, w / w.sum()


def unique_count_p_value(features, i):
    """The conditional χ² test of (a) for trajectory i."""
    counts = features.sum(axis=1)  # m_k, [C, K]
    unique = features[:, i] & (counts == 1)
    u = unique.sum(axis=1)
    k_plus_others = (counts > 0).sum(axis=1) - u
    has_shared = (features[:, i] & (counts > 1)).any(axis=1)
    statistic, dof = 0.0, 0
    for k0, shared in set(zip(k_plus_others.tolist(), has_shared.tolist(), strict=True)):
        group = (k_plus_others == k0) & (has_shared == shared)
        support, pmf = truncated_poisson(0 if shared else 1, MAX_SKILLS - k0)
        assert np.isin(u[group], support).all()
        observed = np.array([(u[group] == v).sum() for v in support])
        s, d = merged_chi_square(observed, group.sum() * pmf)
        statistic, dof = statistic + s, dof + d
    return stats.chi2.sf(statistic, dof), dof


def k_plus_p_value(features, matrices, probabilities):
    exact = np.bincount(matrices.any(axis=1).sum(axis=1), probabilities, minlength=MAX_SKILLS + 1)
    observed = np.bincount(features.any(axis=1).sum(axis=1), minlength=MAX_SKILLS + 1)
    assert observed[0] == 0 and exact[0] == 0
    statistic, dof = merged_chi_square(observed[1:], len(features) * exact[1:])
    return stats.chi2.sf(statistic, dof)


@pytest.mark.parametrize("group", ["stationary start", "default start"])
def test_unique_skills_are_truncated_poisson(draws, group):
    features, accepted, _, _ = draws
    rows = slice(0, NUM_CHAINS) if group == "stationary start" else slice(NUM_CHAINS, None)
    assert accepted[rows, 1].sum() > 0 and accepted[rows, 2].sum() > 0  # births, deaths
    results = [unique_count_p_value(features[rows], i) for i in range(N)]
    print(group, results)
    for p_value, dof in results:
        assert dof >= 3
        assert p_value > P_THRESHOLD, results


@pytest.mark.parametrize("group", ["stationary start", "default start"])
def test_number_of_skills_follows_truncated_ibp(draws, group):
    features, _, matrices, probabilities = draws
    rows = slice(0, NUM_CHAINS) if group == "stationary start" else slice(NUM_CHAINS, None)
    p_value = k_plus_p_value(features[rows], matrices, probabilities)
    print(group, p_value)
    assert p_value > P_THRESHOLD


def test_enumerated_ibp_reproduces_design_check():
    """The enumeration used as reference reproduces docs/design.md §7's numbers (N=2, γ=c=1,
    K_max=3, rows non-empty): P(K⁺ = 1, 2, 3) = 24/91, 42/91, 25/91."""
    bits = np.array(list(itertools.product([False, True], repeat=6))).reshape(-1, 2, 3)
    bits = bits[bits.any(axis=2).all(axis=1)]
    p = np.exp(np.asarray(ibp_log_prob(jnp.asarray(bits), 1.0, 1.0), np.float64))
    law = np.bincount(bits.any(axis=1).sum(axis=1), p, minlength=4)[1:]
    np.testing.assert_allclose(law / law.sum(), np.array([24, 42, 25]) / 91, atol=1e-6)
