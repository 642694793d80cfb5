"""The NPBRS sweep against the exact posterior of a problem small enough to enumerate.

N = 2 trajectories of 3 steps, K_max = 3 skill slots, every hyperparameter fixed and the
skill rewards fixed (``reward_update="fixed"``), distinct per slot. The exact posterior of
(F, z) integrates the transition weights out analytically (Dirichlet-multinomial):

    p(F, z | a, s) ∝ exp(ibp_log_prob(F))                         slot-labelled IBP, K⁺ <= K_max
                     ∏_i 1/|f_i| ∏_{j∈f_i} Γ(A_j)/Γ(A_j + n_ij·) ∏_{k∈f_i} Γ(a_jk + n_ijk)/Γ(a_jk)
                     ∏_{i,t} π_{z_it}(a_it | s_it),

a_jk = α + κ[j = k] over k ∈ f_i, A_j = Σ_k a_jk, n_i the transition counts of z_i. Only rows
of F with at least one skill have mass (z_i0 ~ Uniform(f_i)); the IBP's truncation normaliser
does not depend on F and cancels.

**Labels.** Every slot keeps its own fixed reward, inactive slots included (the "fixed"
update touches no slot and a "prior" birth keeps the slot's value), so slots are
distinguishable: the chain targets p(F, z, η | data, w) over *labelled* F, and that is what
is compared (with the IBP's slot factor (K_max − K⁺)!/K_max! included by ``ibp_log_prob``).

**Design of the χ² tests.** 2 x 1500 independent chains, 20 sweeps each (2 x 6000 and 40
sweeps in the slow variant), run in one vmapped, jitted scan. (i) *Stationarity*: chains
start from exact posterior draws of (F, z) with η drawn from its exact conditional (written
here in NumPy), so if every move leaves the posterior invariant, the state after every
sweep is again an exact posterior draw, independent across chains: the χ² test is exact,
with no autocorrelation or burn-in to account for. The state is tested after 1 sweep and
after the last sweep. (ii) *Convergence*: chains started from NPBRS's default state (one
global skill, slot 0) are tested after the last sweep. Each χ² test uses the p-value
threshold 1e-3 (categories with expected count < 5 merged); 4 statistics (F, K⁺, z_0, z_1)
x 3 samples = 12 tests per variant; the default run has two variants (every trajectory
proposes a birth or death each sweep; one random trajectory does, the path large data sets
take), 24 tests, a family-wise false-alarm rate <= 2.4% (Bonferroni). The η update is
tested on its own by KS tests (see its test).
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from scipy.special import gammaln, logsumexp

from npbrs.bphmm import NPBRSConfig, NPBRSData, NPBRSState, ibp_log_prob, initial_state, sweep
from npbrs.bphmm.likelihood import skill_log_policies, skill_tables
from npbrs.bphmm.moves import sample_transition_weights
from npbrs.irl.maxent import SoftVIConfig
from ring_mdp import ring_mdp

pytestmark = pytest.mark.exact

# (chains per group, sweeps); the large variant is marked slow
SIZES = {"default": (1500, 20), "births on a subset": (1500, 20), "large": (6000, 40)}
P_THRESHOLD = 1e-3  # per χ² test; 24 tests -> family-wise false-alarm rate <= 2.4%

MASS, CONCENTRATION, ALPHA, KAPPA = 1.5, 1.0, 1.0, 2.0
MAX_SKILLS = 3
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
# Two trajectories of 3 steps on a 3-state ring (actions: left, stay, right).
STATES = np.array([[0, 1, 2, 0], [1, 1, 0, 0]], np.int32)
ACTIONS = np.array([[2, 2, 2], [1, 0, 1]], np.int32)
# Skill k's reward is 1.5 at state k: three distinct policies.
REWARD_WEIGHTS = 1.5 * np.eye(MAX_SKILLS, dtype=np.float32)


def make_data(states, actions) -> NPBRSData:
    n = states.shape[0]
    return NPBRSData(
        states=jnp.asarray(states, jnp.int32),
        actions=jnp.asarray(actions, jnp.int32),
        lengths=jnp.full(n, actions.shape[1], jnp.int32),
        frozen=jnp.zeros(n, bool),
        birth_pool=jnp.zeros((1, MAX_SKILLS), jnp.float32),
        birth_sets=jnp.zeros((n, 1), jnp.int32),
        mdp=ring_mdp(),
        reward_features=jnp.eye(3, dtype=jnp.float32),
    )


# ------------------------------------------------------------------------------------------
# The exact posterior by enumeration (NumPy, written independently of the sampler).


def dirichlet_multinomial_log_prob(z, active, alpha, kappa):
    """log p(z | f) with η integrated out: uniform start, one Dirichlet row per j in f."""
    num_skills = len(active)
    idx = np.flatnonzero(active)
    counts = np.zeros((num_skills, num_skills))
    for previous, following in itertools.pairwise(z):
        counts[previous, following] += 1
    total = -np.log(len(idx))
    for j in idx:
        a = alpha + kappa * (idx == j)
        n = counts[j, idx]
        total += gammaln(a.sum()) - gammaln(a.sum() + n.sum()) + np.sum(gammaln(a + n) - gammaln(a))
    return total


def exact_posterior(table, states, actions, mass, concentration, alpha, kappa, max_skills):
    """Every (F, z) with positive mass and its posterior probability.

    Returns (features bool[M, N, K], modes int[M, N, T], probabilities float[M]).
    """
    n, t = actions.shape
    all_features, all_modes, log_weights = [], [], []
    for bits in itertools.product([False, True], repeat=n * max_skills):
        features = np.array(bits).reshape(n, max_skills)
        if not features.any(axis=1).all():
            continue
        log_prior_f = float(ibp_log_prob(features, mass, concentration))
        per_trajectory = []
        for i in range(n):
            options = []
            for z in itertools.product(np.flatnonzero(features[i]), repeat=t):
                emissions = sum(table[states[i, s], actions[i, s], z[s]] for s in range(t))
                log_w = dirichlet_multinomial_log_prob(z, features[i], alpha, kappa) + emissions
                options.append((z, log_w))
            per_trajectory.append(options)
        for combo in itertools.product(*per_trajectory):
            all_features.append(features)
            all_modes.append(np.array([z for z, _ in combo]))
            log_weights.append(log_prior_f + sum(w for _, w in combo))
    log_weights = np.array(log_weights)
    return (np.array(all_features), np.array(all_modes),
            np.exp(log_weights - logsumexp(log_weights)))


def exact_transition_weights(rng, features, modes, alpha, kappa):
    """η_i | z_i exactly: for j in f_i, Gamma(|f_i|α + κ) scale x Dir(α + κ e_j + n_ij) over
    f_i; every other entry from its Gamma(α + κ[j = k], 1) prior. float[N, K, K]."""
    n, num_skills = features.shape
    eta = rng.gamma(alpha + kappa * np.eye(num_skills), size=(n, num_skills, num_skills))
    for i in range(n):
        idx = np.flatnonzero(features[i])
        counts = np.zeros((num_skills, num_skills))
        for previous, following in itertools.pairwise(modes[i]):
            counts[previous, following] += 1
        for j in idx:
            a = alpha + kappa * (idx == j)
            direction = rng.dirichlet(a + counts[j, idx])
            eta[i, j, idx] = rng.gamma(a.sum()) * direction
    return np.maximum(eta, np.finfo(np.float32).tiny)


# ------------------------------------------------------------------------------------------
# Running many chains at once.


@functools.partial(jax.jit, static_argnames=("config", "num_sweeps"))
def run_chains(keys, states: NPBRSState, data: NPBRSData, config, num_sweeps: int):
    """vmap over chains of a scan over sweeps: F and z after every sweep, accepted counts."""

    def one_chain(key, state):
        def body(state, key_sweep):
            state, info = sweep(key_sweep, state, data, config)
            return state, (state.features, state.modes, info.accepted)

        _, (features, modes, accepted) = jax.lax.scan(
            body, state, jax.random.split(key, num_sweeps)
        )
        return features, modes, jnp.sum(accepted, axis=0)

    return jax.vmap(one_chain)(keys, states)


def chi_square_p_value(observed_labels, probabilities):
    """χ² goodness of fit of integer labels to ``probabilities``; cells with expected < 5
    are merged into one (and dropped if that still has expected < 5)."""
    total = len(observed_labels)
    observed = np.bincount(observed_labels, minlength=len(probabilities)).astype(float)
    expected = total * probabilities
    small = expected < 5
    assert observed[probabilities == 0].sum() == 0, "the chain visited a zero-probability cell"
    obs = np.append(observed[~small], observed[small].sum())
    exp = np.append(expected[~small], expected[small].sum())
    if exp[-1] < 5:
        obs[-2] += obs[-1]
        exp[-2] += exp[-1]
        obs, exp = obs[:-1], exp[:-1]
    return stats.chisquare(obs, exp).pvalue


def encode(array, base):
    """Integer code of each row of a [M, L] array of digits in ``range(base)``."""
    return array.reshape(array.shape[0], -1) @ (base ** np.arange(array[0].size))


@pytest.fixture(scope="module")
def problem():
    data = make_data(STATES, ACTIONS)
    table = np.asarray(skill_log_policies(data, REWARD_WEIGHTS, CONFIG))
    features, modes, probabilities = exact_posterior(
        table, STATES, ACTIONS, MASS, CONCENTRATION, ALPHA, KAPPA, MAX_SKILLS
    )
    return data, table, features, modes, probabilities


def batched_state(features, modes, eta, table, data):
    c = features.shape[0]
    values = skill_tables(data, REWARD_WEIGHTS, CONFIG)[1]
    state = NPBRSState(
        features=jnp.asarray(features, bool),
        transition_weights=jnp.asarray(eta, jnp.float32),
        modes=jnp.asarray(modes, jnp.int32),
        reward_weights=jnp.broadcast_to(jnp.asarray(REWARD_WEIGHTS), (c, *REWARD_WEIGHTS.shape)),
        log_policies=jnp.broadcast_to(jnp.asarray(table), (c, *table.shape)),
        soft_values=jnp.broadcast_to(values, (c, *values.shape)),
        mass=jnp.full(c, MASS, jnp.float32),
        alpha=jnp.full(c, ALPHA, jnp.float32),
        kappa=jnp.full(c, KAPPA, jnp.float32),
        log_joint=jnp.zeros(c, jnp.float32),
    )
    return state


@pytest.fixture(scope="module",
                params=["default", "births on a subset",
                        pytest.param("large", marks=pytest.mark.slow)])
def chains(problem, request):
    num_chains, num_sweeps = SIZES[request.param]
    # "births on a subset": one random trajectory of the two proposes a birth or death per
    # sweep (the path large data sets take).
    config = (replace(CONFIG, birth_death_per_sweep=1) if request.param == "births on a subset"
              else CONFIG)
    data, table, features, modes, probabilities = problem
    rng = np.random.default_rng(20240604)
    # (i) stationary start: exact posterior draws of (F, z), η from its exact conditional.
    index = rng.choice(len(probabilities), size=num_chains, p=probabilities)
    eta = np.stack([exact_transition_weights(rng, features[m], modes[m], ALPHA, KAPPA)
                    for m in index])
    stationary = batched_state(features[index], modes[index], eta, table, data)
    # (ii) NPBRS's default start: every trajectory uses slot 0 only.
    start = initial_state(jax.random.key(0), data, CONFIG, reward_weights=REWARD_WEIGHTS)
    default = jax.tree.map(lambda x: jnp.broadcast_to(x, (num_chains, *x.shape)), start)
    default = default._replace(transition_weights=jnp.asarray(
        rng.gamma(ALPHA + KAPPA * np.eye(MAX_SKILLS), size=(num_chains, 2, 3, 3)), jnp.float32))
    keys = jax.random.split(jax.random.key(1), 2 * num_chains)
    both = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), stationary, default)
    out_features, out_modes, accepted = run_chains(keys, both, data, config, num_sweeps)
    return (np.asarray(out_features), np.asarray(out_modes), np.asarray(accepted),
            num_chains)


def marginal_tests(features_draws, modes_draws, problem):
    """p-values of the χ² tests of F (labelled), K⁺, z_0 and z_1."""
    _, _, features, modes, probabilities = problem
    f_code = encode(features.astype(int), 2)
    k_plus = features.any(axis=1).sum(axis=1)
    p_f = np.bincount(f_code, probabilities, minlength=2 ** 6)
    p_k = np.bincount(k_plus, probabilities, minlength=MAX_SKILLS + 1)
    out = {
        "F": chi_square_p_value(encode(features_draws.astype(int), 2), p_f),
        "K+": chi_square_p_value(features_draws.any(axis=1).sum(axis=1), p_k),
    }
    for i in range(2):
        p_z = np.bincount(encode(modes[:, i], MAX_SKILLS), probabilities,
                          minlength=MAX_SKILLS**3)
        out[f"z_{i}"] = chi_square_p_value(encode(modes_draws[:, i], MAX_SKILLS), p_z)
    return out


@pytest.mark.parametrize("sample, sweep_index", [("stationary", 0), ("stationary", -1),
                                                 ("default start", -1)])
def test_chain_marginals_match_exact_posterior(problem, chains, sample, sweep_index):
    features, modes, accepted, num_chains = chains
    rows = slice(0, num_chains) if sample == "stationary" else slice(num_chains, None)
    p_values = marginal_tests(features[rows, sweep_index], modes[rows, sweep_index], problem)
    print(sample, sweep_index, p_values)
    # Every F move is exercised (flip, birth, death accepted in some chain).
    assert np.all(accepted[rows, :3].sum(axis=0) > 0)
    assert min(p_values.values()) > P_THRESHOLD, p_values


# ------------------------------------------------------------------------------------------
# The η update against its exact Dirichlet x Gamma conditional.

ETA_DRAWS = 4000
ETA_FEATURES = np.array([[True, True, True], [True, False, True]])
ETA_MODES = np.array([[0, 0, 1, 1, 1, 2, 0, 0], [2, 2, 2, 0, 0, 2, 2, 2]], np.int32)
ETA_FALSE_ALARM = 0.01  # family-wise, Bonferroni over every KS / correlation test


@functools.partial(jax.jit, static_argnames="config")
def eta_draws(keys, state, data, config):
    return jax.vmap(lambda key: sample_transition_weights(key, state, data, config)[0]
                    .transition_weights)(keys)


def test_transition_weights_match_exact_conditional():
    n, t = ETA_MODES.shape
    states = np.zeros((n, t + 1), np.int32)
    data = make_data(states, np.zeros((n, t), np.int32))
    state = initial_state(jax.random.key(4), data, CONFIG, features=ETA_FEATURES,
                          modes=ETA_MODES, reward_weights=REWARD_WEIGHTS)
    # distinct α and κ from the chain's fixed values: the move reads them from the state
    alpha, kappa = 0.7, 3.0
    state = state._replace(alpha=jnp.float32(alpha), kappa=jnp.float32(kappa))
    eta = np.asarray(eta_draws(jax.random.split(jax.random.key(5), ETA_DRAWS), state, data,
                               CONFIG), np.float64)
    p_values = {}
    for i in range(n):
        idx = np.flatnonzero(ETA_FEATURES[i])
        counts = np.zeros((MAX_SKILLS, MAX_SKILLS))
        for previous, following in itertools.pairwise(ETA_MODES[i]):
            counts[previous, following] += 1
        for j in range(MAX_SKILLS):
            shape = alpha + kappa * (np.arange(MAX_SKILLS) == j)
            if j not in idx:  # a row outside f_i: the prior, entry by entry
                for k in range(MAX_SKILLS):
                    p_values[f"prior eta[{i},{j},{k}]"] = stats.kstest(
                        eta[:, i, j, k], stats.gamma(shape[k]).cdf).pvalue
                continue
            a = shape[idx] + counts[j, idx]
            scale = eta[:, i, j, idx].sum(axis=1)
            direction = eta[:, i, j, idx] / scale[:, None]
            p_values[f"scale[{i},{j}]"] = stats.kstest(
                scale, stats.gamma(shape[idx].sum()).cdf).pvalue
            for position, k in enumerate(idx):
                p_values[f"direction[{i},{j},{k}]"] = stats.kstest(
                    direction[:, position], stats.beta(a[position], a.sum() - a[position]).cdf
                ).pvalue
                # scale and direction are independent (Spearman ρ = 0)
                p_values[f"independence[{i},{j},{k}]"] = stats.spearmanr(
                    scale, direction[:, position]).pvalue
            for k in set(range(MAX_SKILLS)) - set(idx):  # columns outside f_i: the prior
                p_values[f"prior eta[{i},{j},{k}]"] = stats.kstest(
                    eta[:, i, j, k], stats.gamma(shape[k]).cdf).pvalue
    print(min(p_values.values()), len(p_values))
    assert min(p_values.values()) > ETA_FALSE_ALARM / len(p_values), p_values
