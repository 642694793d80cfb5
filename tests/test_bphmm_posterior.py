"""The NPBRS sweep against the exact posterior of problems small enough to enumerate.

N = 2 trajectories of 3 steps on a 3-state ring, K_max = 3 skill slots, every
hyperparameter fixed. The exact posterior of (F, z) integrates the transition weights out
analytically (Dirichlet-multinomial):

    p(F, z | a, s) ∝ exp(ibp_log_prob(F))                         slot-labelled IBP, K⁺ <= K_max
                     ∏_i 1/|f_i| ∏_{j∈f_i} Γ(A_j)/Γ(A_j + n_ij·) ∏_{k∈f_i} Γ(a_jk + n_ijk)/Γ(a_jk)
                     ∏_{k active} E_k(steps of k),

a_jk = α + κ[j = k] over k ∈ f_i, A_j = Σ_k a_jk, n_i the transition counts of z_i, and
E_k the evidence of skill k's steps. Only rows of F with at least one skill have mass
(z_i0 ~ Uniform(f_i)); the IBP's truncation normaliser does not depend on F and cancels.

**Scenarios** (each a different path through the sweep, chosen so that a bug on that path
moves the marginals):

- ``fixed rewards``: every slot keeps its own fixed, distinct reward (the "fixed" reward
  update touches no slot and a "prior" birth keeps the slot's value), so slots are
  distinguishable and E_k = ∏ π_k(a | s) over k's steps; c = 1, γ = 1.5.
- ``births on a subset``: the same, but one random trajectory of the two proposes a birth
  or death per sweep (the path large data sets take).
- ``c and gamma``: the same with concentration c = 2.5 and mass γ = 0.6, so that a move
  that used c = 1 or γ = 1 anywhere (the flips' IBP ratio m / (N − 1 + c − m), the birth
  rate λ = γc / (c + N − 1)) is caught; at c = 1 such a bug is invisible.
- ``data births``: the data-driven birth proposal (NPBRS's default): a born skill's reward
  w* ~ q_i = 1/2 p0 + 1/2 N(μ_i, s²), with a one-dimensional reward feature so that the
  skills' rewards can be integrated out by quadrature: E_k = ∫ N(w; 0, σ²) ∏ π_w(a | s) dw,
  computed on a grid with a soft value iteration written here in NumPy. The rewards are
  otherwise fixed ("fixed" update), so the chain targets p(F, z, w_active | data) and its
  (F, z) marginal is the enumerated one. c = 0.5, γ = 1.2.
- ``padded``: ``c and gamma`` on data padded (`npbrs.bphmm.data.pad_data`) to 4 rows of 5
  steps, with the padding rows' (zero) frozen statistics stored, as a curriculum run pads
  every task to one compiled shape: the two padding rows and the padded steps must change
  nothing (the IBP's N stays 2, no move visits or counts them).
- ``split-merge``: ``c and gamma`` with two split-or-merge proposals per sweep
  (`npbrs.bphmm.moves.split_merge`, the new skill taking the free slot's fixed reward);
- ``split-merge data``: ``data births`` with two split-or-merge proposals per sweep, a
  split drawing the new skill's reward from anchor j's q_j.
- ``large``: ``fixed rewards`` with 4x the chains and 2x the sweeps.

The last three are marked slow (``-m exact`` runs them).

**Design of the χ² tests.** Per scenario, 2 x 1500 independent chains (2 x 6000 in the slow
variant), run in one vmapped, jitted scan. (i) *Stationarity*: chains start from exact
posterior draws of (F, z) (and, with data births, of each active skill's reward given its
steps, by inverse CDF on the quadrature grid), with η drawn from its exact conditional
(written here in NumPy); if every move leaves the posterior invariant, the state after every
sweep is again an exact posterior draw, independent across chains: the χ² test is exact,
with no autocorrelation or burn-in to account for. The state is tested after 1 sweep and
after the last sweep. (ii) *Convergence*: chains started from NPBRS's default state (one
global skill, slot 0) are tested after the last sweep.

Statistics: F (slot-labelled), each row f_i, K⁺, and each trajectory's modes z_i: 6 per
sample x 3 samples = 18 χ² tests per scenario, each at the p-value threshold 2e-4
(categories with expected count < 5 merged). Family-wise false-alarm rate (Bonferroni):
5 scenarios x 18 + 3 KS tests of w = 93 tests, <= 1.86% in the default run; with the slow
scenarios (``split-merge``, ``split-merge data`` and ``large``; ``-m exact`` runs them) 150
tests, <= 3.0%. The η update is tested on
its own by KS tests (see its test; 1%).
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from scipy.special import gammaln, logsumexp

from npbrs.bphmm import NPBRSConfig, NPBRSData, NPBRSState, ibp_log_prob, initial_state, sweep
from npbrs.bphmm.data import pad_data, with_frozen_statistics
from npbrs.bphmm.likelihood import skill_log_policies, skill_tables
from npbrs.bphmm.moves import sample_transition_weights
from npbrs.rl.soft import SoftVIConfig
from ring_mdp import ring_mdp

pytestmark = pytest.mark.exact

P_THRESHOLD = 2e-4  # per test; 93 tests -> family-wise false-alarm rate <= 1.86% (3.0%
#                     with the slow scenarios, 150 tests)

ALPHA, KAPPA = 1.0, 2.0
MAX_SKILLS = 3
SOFT_VI = SoftVIConfig(discount=0.5, inverse_temperature=1.0, tolerance=1e-6)
# Two trajectories of 3 steps on a 3-state ring (actions: left, stay, right).
STATES = np.array([[0, 1, 2, 0], [1, 1, 0, 0]], np.int32)
ACTIONS = np.array([[2, 2, 2], [1, 0, 1]], np.int32)
# Fixed-reward scenarios: skill k's reward is 1.5 at state k, three distinct policies.
REWARD_WEIGHTS = 1.5 * np.eye(MAX_SKILLS, dtype=np.float32)
# Data-birth scenario: one reward feature phi(s) = (1, 0, -1): w > 0 heads for state 0,
# w < 0 for state 2. Each trajectory proposes around its own pool centre.
LINE_FEATURE = np.array([[1.0], [0.0], [-1.0]], np.float32)
BIRTH_POOL = np.array([[1.0], [2.0]], np.float32)
BIRTH_SETS = np.array([[0], [1]], np.int32)
GRID = np.linspace(-8.0, 8.0, 4001)  # quadrature over w (prior std 1): tails < e^-32


def base_config(**changes) -> NPBRSConfig:
    settings = dict(
        max_skills=MAX_SKILLS,
        concentration=1.0,
        fixed_mass=1.5,
        fixed_alpha=ALPHA,
        fixed_kappa=KAPPA,
        reward_update="fixed",
        birth_proposal="prior",
        soft_vi=SOFT_VI,
    )
    return NPBRSConfig(**{**settings, **changes})


@dataclass(frozen=True)
class Scenario:
    config: NPBRSConfig
    data_driven: bool = False
    num_chains: int = 1500
    num_sweeps: int = 20
    padded: bool = False


SCENARIOS = {
    "fixed rewards": Scenario(base_config()),
    "births on a subset": Scenario(base_config(birth_death_per_sweep=1)),
    "c and gamma": Scenario(base_config(concentration=2.5, fixed_mass=0.6)),
    "data births": Scenario(
        base_config(
            concentration=0.5, fixed_mass=1.2, birth_proposal="data", data_proposal_std=0.3
        ),
        data_driven=True,
    ),
    "padded": Scenario(base_config(concentration=2.5, fixed_mass=0.6), padded=True),
    "split-merge": Scenario(
        base_config(concentration=2.5, fixed_mass=0.6, split_merge_per_sweep=2)
    ),
    "split-merge data": Scenario(
        base_config(
            concentration=0.5,
            fixed_mass=1.2,
            birth_proposal="data",
            data_proposal_std=0.3,
            split_merge_per_sweep=2,
        ),
        data_driven=True,
    ),
    "large": Scenario(base_config(), num_chains=6000, num_sweeps=40),
}
PADDED_SHAPE = (4, 5)  # rows, steps of the "padded" scenario's data


def make_data(states, actions, data_driven: bool = False) -> NPBRSData:
    n = states.shape[0]
    return NPBRSData(
        states=jnp.asarray(states, jnp.int32),
        actions=jnp.asarray(actions, jnp.int32),
        lengths=jnp.full(n, actions.shape[1], jnp.int32),
        frozen=jnp.zeros(n, bool),
        birth_pool=jnp.asarray(
            BIRTH_POOL if data_driven else np.zeros((1, MAX_SKILLS)), jnp.float32
        ),
        birth_sets=jnp.asarray(BIRTH_SETS if data_driven else np.zeros((n, 1)), jnp.int32),
        mdp=ring_mdp(),
        reward_features=jnp.asarray(LINE_FEATURE if data_driven else np.eye(3), jnp.float32),
    )


# ------------------------------------------------------------------------------------------
# The exact posterior by enumeration (NumPy, written independently of the sampler).


def ring_log_policies(rewards, discount):
    """log π(a | s) float[G, S, A] of arrival rewards float[G, S] on the ring (actions left,
    stay, right) by soft value iteration in NumPy (τ = 1)."""
    num_states = rewards.shape[1]
    successor = (np.arange(num_states)[:, None] + np.array([-1, 0, 1])[None]) % num_states
    values = np.zeros_like(rewards)
    for _ in range(200):  # a contraction at rate 1/2: exact to float64
        q = rewards[:, successor] + discount * values[:, successor]  # [G, S, A]
        values = logsumexp(q, axis=2)
    return q - values[:, :, None]


class Evidence:
    """log E_k of a skill given the (state, action) counts of its steps."""

    def __init__(self, scenario: Scenario, table):
        self.data_driven = scenario.data_driven
        self.table = table  # the fixed rewards' float[S, A, K]
        if self.data_driven:
            rewards = GRID[:, None] * LINE_FEATURE[:, 0][None, :]
            self.grid_log_policy = ring_log_policies(rewards, SOFT_VI.discount)  # [G, S, A]
            std = scenario.config.reward_prior_std
            self.grid_log_prior = stats.norm(0, std).logpdf(GRID) + np.log(
                np.gradient(GRID)
            )  # quadrature weights
        self.cache = {}

    def grid_log_posterior(self, counts):
        """Unnormalised log p(w | steps) on the grid (prior x likelihood x cell width)."""
        return self.grid_log_prior + np.einsum("gsa,sa->g", self.grid_log_policy, counts)

    def __call__(self, slot, counts) -> float:
        if not self.data_driven:
            return float(np.sum(counts * self.table[:, :, slot]))
        key = counts.tobytes()
        if key not in self.cache:
            self.cache[key] = float(logsumexp(self.grid_log_posterior(counts)))
        return self.cache[key]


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


def exact_posterior(evidence: Evidence, states, actions, config: NPBRSConfig):
    """Every (F, z) with positive mass and its posterior probability.

    Returns (features bool[M, N, K], modes int[M, N, T], probabilities float[M]).
    """
    n, t = actions.shape
    num_states, num_actions = 3, 3
    all_features, all_modes, log_weights = [], [], []
    for bits in itertools.product([False, True], repeat=n * MAX_SKILLS):
        features = np.array(bits).reshape(n, MAX_SKILLS)
        if not features.any(axis=1).all():
            continue
        log_prior_f = float(ibp_log_prob(features, config.fixed_mass, config.concentration))
        per_trajectory = [
            [
                (np.array(z), dirichlet_multinomial_log_prob(z, features[i], ALPHA, KAPPA))
                for z in itertools.product(np.flatnonzero(features[i]), repeat=t)
            ]
            for i in range(n)
        ]
        for combo in itertools.product(*per_trajectory):
            modes = np.array([z for z, _ in combo])
            log_w = log_prior_f + sum(w for _, w in combo)
            for k in np.flatnonzero(features.any(axis=0)):
                counts = np.zeros((num_states, num_actions))
                np.add.at(counts, (states[:, :-1][modes == k], actions[modes == k]), 1)
                log_w += evidence(k, counts)
            all_features.append(features)
            all_modes.append(modes)
            log_weights.append(log_w)
    log_weights = np.array(log_weights)
    return (
        np.array(all_features),
        np.array(all_modes),
        np.exp(log_weights - logsumexp(log_weights)),
    )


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


def exact_reward_weights(
    rng, evidence: Evidence, features, modes, std, states=STATES, actions=ACTIONS
):
    """float[K, 1]: each active skill's w | its steps (inverse CDF on the quadrature grid,
    uniform within a cell), every unused slot's from the prior."""
    weights = rng.normal(0.0, std, size=(MAX_SKILLS, 1))
    for k in np.flatnonzero(features.any(axis=0)):
        counts = np.zeros((3, 3))
        np.add.at(counts, (states[:, :-1][modes == k], actions[modes == k]), 1)
        log_density = evidence.grid_log_posterior(counts)
        cdf = np.cumsum(np.exp(log_density - log_density.max()))
        cell = np.searchsorted(cdf, rng.uniform() * cdf[-1])
        width = GRID[1] - GRID[0]
        weights[k, 0] = GRID[cell] + width * (rng.uniform() - 0.5)
    return weights.astype(np.float32)


# ------------------------------------------------------------------------------------------
# Running many chains at once.


@functools.partial(jax.jit, static_argnames=("config", "num_sweeps"))
def run_chains(keys, states: NPBRSState, data: NPBRSData, config, num_sweeps: int):
    """vmap over chains of a scan over sweeps: F, z and w after every sweep, accepted
    counts."""

    def one_chain(key, state):
        def body(state, key_sweep):
            state, info = sweep(key_sweep, state, data, config)
            return state, (state.features, state.modes, state.reward_weights, info.accepted)

        _, (features, modes, weights, accepted) = jax.lax.scan(
            body, state, jax.random.split(key, num_sweeps)
        )
        return features, modes, weights, jnp.sum(accepted, axis=0)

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


def pad_states(states: NPBRSState, data: NPBRSData) -> NPBRSState:
    """Chains' states (leading chain axis) of the real rows, padded as ``data``: no skill,
    modes -1, and transition weights for the padding rows (never read)."""
    rows = data.num_trajectories - states.features.shape[1]
    steps = data.max_length - states.modes.shape[2]
    return states._replace(
        features=jnp.pad(states.features, ((0, 0), (0, rows), (0, 0))),
        modes=jnp.pad(states.modes, ((0, 0), (0, rows), (0, steps)), constant_values=-1),
        transition_weights=jnp.pad(
            states.transition_weights, ((0, 0), (0, rows), (0, 0), (0, 0)), constant_values=1.0
        ),
    )


@functools.cache
def problem(name: str):
    scenario = SCENARIOS[name]
    data = make_data(STATES, ACTIONS, scenario.data_driven)
    if scenario.padded:
        data = pad_data(data, *PADDED_SHAPE)
        start = initial_state(
            jax.random.key(0), data, scenario.config, reward_weights=REWARD_WEIGHTS
        )
        data = with_frozen_statistics(data, start)  # the padding rows' (zero) statistics
    table = (
        None
        if scenario.data_driven
        else np.asarray(skill_log_policies(data, REWARD_WEIGHTS, scenario.config))
    )
    evidence = Evidence(scenario, table)
    features, modes, probabilities = exact_posterior(evidence, STATES, ACTIONS, scenario.config)
    return data, evidence, features, modes, probabilities


def batched_state(features, modes, eta, weights, data, config):
    c = features.shape[0]
    tables, values = jax.vmap(lambda w: skill_tables(data, w, config))(jnp.asarray(weights))
    return NPBRSState(
        features=jnp.asarray(features, bool),
        transition_weights=jnp.asarray(eta, jnp.float32),
        modes=jnp.asarray(modes, jnp.int32),
        reward_weights=jnp.asarray(weights, jnp.float32),
        log_policies=tables,
        soft_values=values,
        mass=jnp.full(c, config.fixed_mass, jnp.float32),
        alpha=jnp.full(c, ALPHA, jnp.float32),
        kappa=jnp.full(c, KAPPA, jnp.float32),
        log_joint=jnp.zeros(c, jnp.float32),
    )


@pytest.fixture(
    scope="module",
    params=[
        "fixed rewards",
        "births on a subset",
        "c and gamma",
        "data births",
        "padded",
        # the move alone is tested in the default run
        # (test_bphmm_split_merge.py); the whole sweep with it under -m exact
        pytest.param("split-merge", marks=pytest.mark.slow),
        pytest.param("split-merge data", marks=pytest.mark.slow),
        pytest.param("large", marks=pytest.mark.slow),
    ],
)
def chains(request):
    return run_scenario(request.param)


def stationary_states(
    rng,
    scenario: Scenario,
    data,
    evidence: Evidence,
    features,
    modes,
    probabilities,
    num_chains: int,
    states=STATES,
    actions=ACTIONS,
):
    """Chains' states (leading chain axis) at exact posterior draws of (F, z), with w (data
    births) and η drawn from their exact conditionals."""
    config = scenario.config
    index = rng.choice(len(probabilities), size=num_chains, p=probabilities)
    eta = np.stack(
        [exact_transition_weights(rng, features[m], modes[m], ALPHA, KAPPA) for m in index]
    )
    if scenario.data_driven:
        weights = np.stack(
            [
                exact_reward_weights(
                    rng, evidence, features[m], modes[m], config.reward_prior_std, states, actions
                )
                for m in index
            ]
        )
    else:
        weights = np.broadcast_to(REWARD_WEIGHTS, (num_chains, *REWARD_WEIGHTS.shape))
    return batched_state(features[index], modes[index], eta, weights, data, config)


def run_scenario(name: str):
    """(name, F, z and w draws, accepted counts, chains per group) of a scenario's chains:
    the first half started at the posterior, the second at NPBRS's default state."""
    scenario = SCENARIOS[name]
    config, num_chains = scenario.config, scenario.num_chains
    data, evidence, features, modes, probabilities = problem(name)
    rng = np.random.default_rng(20240604)
    # (i) stationary start
    stationary = stationary_states(
        rng, scenario, data, evidence, features, modes, probabilities, num_chains
    )
    if scenario.padded:
        stationary = pad_states(stationary, data)
    # (ii) NPBRS's default start: every trajectory uses slot 0 only (with data births, its
    # reward the MAP fit to all the demonstrations, as `segment` starts).
    start = (
        initial_state(jax.random.key(0), data, config)
        if scenario.data_driven
        else initial_state(jax.random.key(0), data, config, reward_weights=REWARD_WEIGHTS)
    )
    default = jax.tree.map(lambda x: jnp.broadcast_to(x, (num_chains, *x.shape)), start)
    default = default._replace(
        transition_weights=jnp.asarray(
            rng.gamma(
                ALPHA + KAPPA * np.eye(MAX_SKILLS), size=(num_chains, data.num_trajectories, 3, 3)
            ),
            jnp.float32,
        )
    )
    keys = jax.random.split(jax.random.key(1), 2 * num_chains)
    both = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), stationary, default)
    out_features, out_modes, out_weights, accepted = run_chains(
        keys, both, data, config, scenario.num_sweeps
    )
    out_features, out_modes = np.asarray(out_features), np.asarray(out_modes)
    if scenario.padded:  # the padding stays empty; the tests read the real rows and steps
        assert not out_features[:, :, 2:].any() and (out_modes[:, :, 2:] == -1).all()
        assert (out_modes[:, :, :2, 3:] == -1).all()
        out_features, out_modes = out_features[:, :, :2], out_modes[:, :, :2, :3]
    return (
        name,
        out_features,
        out_modes,
        np.asarray(out_weights),
        np.asarray(accepted),
        num_chains,
    )


def reward_pit_values(
    evidence: Evidence, features_draws, modes_draws, weights_draws, states=STATES, actions=ACTIONS
):
    """F(w_k) under the exact conditional p(w_k | steps of k) for every active slot of every
    chain: independent Uniform(0, 1) draws if (F, z, w) follows the posterior."""
    values = []
    for features, modes, weights in zip(features_draws, modes_draws, weights_draws, strict=True):
        for k in np.flatnonzero(features.any(axis=0)):
            counts = np.zeros((3, 3))
            np.add.at(counts, (states[:, :-1][modes == k], actions[modes == k]), 1)
            log_density = evidence.grid_log_posterior(counts)
            cdf = np.cumsum(np.exp(log_density - log_density.max()))
            values.append(np.interp(weights[k, 0], GRID, cdf / cdf[-1]))
    return np.array(values)


def marginal_tests(features_draws, modes_draws, weights_draws, name):
    """p-values of the χ² tests of F (labelled), each row f_i, K⁺ and each z_i; with data
    births also the KS test of the active skills' rewards (`reward_pit_values`)."""
    _, evidence, features, modes, probabilities = problem(name)
    f_code = encode(features.astype(int), 2)
    k_plus = features.any(axis=1).sum(axis=1)
    p_f = np.bincount(f_code, probabilities, minlength=2**6)
    p_k = np.bincount(k_plus, probabilities, minlength=MAX_SKILLS + 1)
    out = {
        "F": chi_square_p_value(encode(features_draws.astype(int), 2), p_f),
        "K+": chi_square_p_value(features_draws.any(axis=1).sum(axis=1), p_k),
    }
    for i in range(2):
        p_row = np.bincount(
            encode(features[:, i].astype(int), 2), probabilities, minlength=2**MAX_SKILLS
        )
        out[f"f_{i}"] = chi_square_p_value(encode(features_draws[:, i].astype(int), 2), p_row)
        p_z = np.bincount(encode(modes[:, i], MAX_SKILLS), probabilities, minlength=MAX_SKILLS**3)
        out[f"z_{i}"] = chi_square_p_value(encode(modes_draws[:, i], MAX_SKILLS), p_z)
    if SCENARIOS[name].data_driven:
        pit = reward_pit_values(evidence, features_draws, modes_draws, weights_draws)
        out["w"] = stats.kstest(pit, "uniform").pvalue
    return out


@pytest.mark.parametrize(
    "sample, sweep_index", [("stationary", 0), ("stationary", -1), ("default start", -1)]
)
def test_chain_marginals_match_exact_posterior(chains, sample, sweep_index):
    name, features, modes, weights, accepted, num_chains = chains
    rows = slice(0, num_chains) if sample == "stationary" else slice(num_chains, None)
    p_values = marginal_tests(
        features[rows, sweep_index], modes[rows, sweep_index], weights[rows, sweep_index], name
    )
    print(name, sample, sweep_index, p_values)
    # Every F move is exercised (flip, birth, death, and split and merge where on, accepted
    # in some chain).
    assert np.all(accepted[rows, :3].sum(axis=0) > 0)
    if SCENARIOS[name].config.split_merge_per_sweep:
        assert np.all(accepted[rows, 8:].sum(axis=0) > 0)
    assert min(p_values.values()) > P_THRESHOLD, p_values


def test_data_births_quadrature_is_accurate():
    """The quadrature grid integrates the prior to 1 and reproduces, for one count table,
    the evidence from an independent adaptive integration."""
    _, evidence, _, _, _ = problem("data births")
    assert np.exp(logsumexp(evidence.grid_log_prior)) == pytest.approx(1.0, abs=1e-9)
    from scipy.integrate import quad

    counts = np.zeros((3, 3))
    counts[0, 2], counts[1, 1], counts[2, 0] = 2, 1, 1

    def integrand(w):
        log_pi = ring_log_policies(np.array([[w, 0.0, -w]]), SOFT_VI.discount)[0]
        return stats.norm.pdf(w) * np.exp(np.sum(counts * log_pi))

    reference = quad(integrand, -12, 12, epsabs=1e-14, limit=200)[0]
    assert evidence(0, counts) == pytest.approx(np.log(reference), abs=1e-6)


# ------------------------------------------------------------------------------------------
# The η update against its exact Dirichlet x Gamma conditional.

ETA_DRAWS = 4000
ETA_FEATURES = np.array([[True, True, True], [True, False, True]])
ETA_MODES = np.array([[0, 0, 1, 1, 1, 2, 0, 0], [2, 2, 2, 0, 0, 2, 2, 2]], np.int32)
ETA_FALSE_ALARM = 0.01  # family-wise, Bonferroni over every KS / correlation test


@functools.partial(jax.jit, static_argnames="config")
def eta_draws(keys, state, data, config):
    return jax.vmap(
        lambda key: sample_transition_weights(key, state, data, config)[0].transition_weights
    )(keys)


def test_transition_weights_match_exact_conditional():
    config = SCENARIOS["fixed rewards"].config
    n, t = ETA_MODES.shape
    states = np.zeros((n, t + 1), np.int32)
    data = make_data(states, np.zeros((n, t), np.int32))
    state = initial_state(
        jax.random.key(4),
        data,
        config,
        features=ETA_FEATURES,
        modes=ETA_MODES,
        reward_weights=REWARD_WEIGHTS,
    )
    # distinct α and κ from the chain's fixed values: the move reads them from the state
    alpha, kappa = 0.7, 3.0
    state = state._replace(alpha=jnp.float32(alpha), kappa=jnp.float32(kappa))
    eta = np.asarray(
        eta_draws(jax.random.split(jax.random.key(5), ETA_DRAWS), state, data, config), np.float64
    )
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
                        eta[:, i, j, k], stats.gamma(shape[k]).cdf
                    ).pvalue
                continue
            a = shape[idx] + counts[j, idx]
            scale = eta[:, i, j, idx].sum(axis=1)
            direction = eta[:, i, j, idx] / scale[:, None]
            p_values[f"scale[{i},{j}]"] = stats.kstest(
                scale, stats.gamma(shape[idx].sum()).cdf
            ).pvalue
            for position, k in enumerate(idx):
                p_values[f"direction[{i},{j},{k}]"] = stats.kstest(
                    direction[:, position], stats.beta(a[position], a.sum() - a[position]).cdf
                ).pvalue
                # scale and direction are independent (Spearman ρ = 0)
                p_values[f"independence[{i},{j},{k}]"] = stats.spearmanr(
                    scale, direction[:, position]
                ).pvalue
            for k in set(range(MAX_SKILLS)) - set(idx):  # columns outside f_i: the prior
                p_values[f"prior eta[{i},{j},{k}]"] = stats.kstest(
                    eta[:, i, j, k], stats.gamma(shape[k]).cdf
                ).pvalue
    print(min(p_values.values()), len(p_values))
    assert min(p_values.values()) > ETA_FALSE_ALARM / len(p_values), p_values
