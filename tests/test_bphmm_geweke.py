"""Geweke's successive-conditional test of the whole NPBRS sweep (Geweke 2004).

Forward sample: independent joint draws (θ, y) ~ p(θ) p(y | θ) by `simulate` (latents from
the NumPyro model, then rollouts). Successive-conditional chain: alternate
θ ← sweep(θ | y) and y ← p(y | θ) (the trajectories regenerated given z and w by a rollout
written here: s_0 ~ start, a_t ~ π_{z_t}(· | s_t), s_{t+1} ~ P(· | s_t, a_t)). If every move
leaves p(θ | y) invariant, the chain's stationary law is p(θ, y), and its marginals match the
forward sample's. The chains start from forward draws, so they are stationary from the first
iteration (no burn-in).

Configuration: every move of the sweep runs (split-merge included, one proposal a sweep),
with the exact MALA reward step
(``reward_update="mala"``), α and κ by MH and γ by Gibbs. The birth proposal is "prior":
"data" fits its proposal pool to the data set once before sampling, which is valid for a
fixed y but here y changes every iteration (the pool would have to be refitted each time;
its ratio is tested exactly in test_bphmm_ratios.py). γ's Gibbs step ignores the truncation
K⁺ <= K_max (the chain's γ-marginal differs from the forward one by the factor
P(K⁺ <= K_max | γ)); the mass prior Gamma(3, 6) and K_max = 5 with N = 2 make
P(K⁺ > K_max) ≈ 2e-3, a bias far below the test's resolution (by enumeration and quadrature,
E[K⁺] = 2.1191 under the model's prior and 2.1159 under the chain's target, against a
standard error of about 0.02 for either mean). The IBP concentration is c = 2, not 1, so
that a move that used c = 1 somewhere (γ's harmonic sum, the flips' or births' prior
ratios) moves the chain's marginals away from the forward ones.

Test: for each test function g, z = (mean_forward − mean_chain) / sqrt(var_f/M + v_chain),
with v_chain the larger of the batch-means and the ESS-based (arviz, over independent chains)
variance of the chain mean; p-value from Student's t with min(number of batches, ESS) − 1
degrees of freedom. Family-wise false-alarm rate 1% (Bonferroni: each of the m test
functions at 0.01/m). The forward sample itself is checked against the exact prior law of K⁺
(enumeration of F, quadrature over γ; χ² at 1e-3), which validates `simulate`.
"""

from __future__ import annotations

import functools
import itertools

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from npbrs.bphmm import (
    NPBRSConfig,
    NPBRSData,
    NPBRSState,
    ibp_log_prob,
    ibp_truncated_log_normalizer,
    simulate,
    sweep,
)
from npbrs.bphmm.kernel import segments_per_trajectory
from npbrs.bphmm.likelihood import (
    emissions_log_likelihood,
    modes_log_prob,
    skill_tables,
    transition_weights_log_prior,
)
from npbrs.bphmm.state import GammaPrior
from npbrs.rl.soft import SoftVIConfig
from ring_mdp import ring_mdp

pytestmark = pytest.mark.exact

N, T, MAX_SKILLS, DIM = 2, 4, 5, 2
# (forward draws, chains, iterations per chain); the long variant is marked slow
SIZES = {"default": (2000, 8, 2000), "long": (8000, 8, 12000)}
BATCH = 100
FAMILY_FALSE_ALARM = 0.01

CONFIG = NPBRSConfig(
    max_skills=MAX_SKILLS,
    concentration=2.0,
    mass_prior=GammaPrior(3.0, 6.0),
    alpha_prior=GammaPrior(2.0, 2.0),
    kappa_prior=GammaPrior(2.0, 1.0),
    reward_prior_std=1.0,
    soft_vi=SoftVIConfig(discount=0.5, inverse_temperature=1.0, tolerance=1e-6),
    reward_update="mala",
    mala_step_size=1.0,
    birth_proposal="prior",
    split_merge_per_sweep=1,
    hyper_step_size=0.4,
)


MDP = ring_mdp()
REWARD_FEATURES = jnp.asarray(np.random.default_rng(5).normal(size=(3, DIM)), jnp.float32) * 1.5


def base_data() -> NPBRSData:
    return NPBRSData(
        states=jnp.zeros((N, T + 1), jnp.int32),
        actions=jnp.zeros((N, T), jnp.int32),
        lengths=jnp.full(N, T, jnp.int32),
        frozen=jnp.zeros(N, bool),
        birth_pool=jnp.zeros((1, DIM), jnp.float32),
        birth_sets=jnp.zeros((N, 1), jnp.int32),
        mdp=MDP,
        reward_features=REWARD_FEATURES,
    )


def summaries(state: NPBRSState, data: NPBRSData) -> dict:
    """Scalar summaries g(θ, y) compared between the two samples."""
    active = jnp.any(state.features, axis=0)
    return {
        "num_skills": jnp.sum(active).astype(jnp.float32),
        "skills_of_trajectory_0": jnp.sum(state.features[0]).astype(jnp.float32),
        "mass": state.mass,
        "alpha": state.alpha,
        "kappa": state.kappa,
        "reward_weight_00": state.reward_weights[0, 0],
        "reward_weight_00_squared": state.reward_weights[0, 0] ** 2,
        # mean squared reward weight of the active skills (those the MALA step moves)
        "active_reward_weights_squared": jnp.sum(
            jnp.where(active[:, None], state.reward_weights**2, 0.0)
        )
        / (DIM * jnp.maximum(jnp.sum(active), 1)),
        "mean_segments": jnp.mean(
            segments_per_trajectory(state.modes, data.lengths).astype(jnp.float32)
        ),
        "first_mode_is_0": (state.modes[0, 0] == 0).astype(jnp.float32),
        "log_eta_000": jnp.log(state.transition_weights[0, 0, 0]),
        "log_prior_features": ibp_log_prob(state.features, state.mass, CONFIG.concentration),
        "log_prior_transitions": transition_weights_log_prior(
            state.transition_weights, state.alpha, state.kappa
        ),
        "log_prob_modes": jnp.sum(
            modes_log_prob(state.modes, state.features, state.transition_weights, data.lengths)
        ),
        "log_likelihood": jnp.sum(emissions_log_likelihood(state.log_policies, data, state.modes)),
    }


def state_from_truth(truth, data) -> NPBRSState:
    table, values = skill_tables(data, truth["reward_weights"], CONFIG)
    return NPBRSState(
        features=truth["features"],
        transition_weights=jnp.maximum(truth["transition_weights"], jnp.finfo(jnp.float32).tiny),
        modes=truth["modes"],
        reward_weights=truth["reward_weights"],
        log_policies=table,
        soft_values=values,
        mass=truth["mass"],
        alpha=truth["alpha"],
        kappa=truth["kappa"],
        log_joint=jnp.float32(0.0),
    )


@jax.jit
def forward_sample(keys):
    """Independent (θ, y) ~ p by `simulate`: the starting states and the test functions."""

    def one(key):
        trajectories, truth = simulate(key, MDP, REWARD_FEATURES, CONFIG, N, T)
        data = base_data()._replace(states=trajectories.states, actions=trajectories.actions)
        state = state_from_truth(truth, data)
        return state, (data.states, data.actions), summaries(state, data)

    return jax.vmap(one)(keys)


def rollout(key, log_policies, modes):
    """y ~ p(y | θ): trajectories given the emission table and the modes."""

    def one(key_i, z):
        key_start, key_steps = jax.random.split(key_i)
        s0 = jax.random.choice(key_start, MDP.num_states, p=MDP.start_probs)

        def step(s, inputs):
            key_t, z_t = inputs
            key_a, key_b = jax.random.split(key_t)
            a = jax.random.categorical(key_a, log_policies[s, :, z_t])
            b = jax.random.categorical(key_b, jnp.log(MDP.next_probs[s, a]))
            return MDP.next_states[s, a, b], (s, a)

        last, (states, actions) = jax.lax.scan(step, s0, (jax.random.split(key_steps, T), z))
        return jnp.concatenate([states, last[None]]).astype(jnp.int32), actions.astype(jnp.int32)

    return jax.vmap(one)(jax.random.split(key, N), modes)


@functools.partial(jax.jit, static_argnames="num_iterations")
def successive_conditional(keys, states: NPBRSState, observations, num_iterations: int):
    """vmap over chains of: θ ← sweep(θ | y), record g(θ, y), y ← p(y | θ)."""

    def one_chain(key, state, observation):
        def body(carry, key_t):
            state, (obs_states, obs_actions) = carry
            key_sweep, key_data = jax.random.split(key_t)
            data = base_data()._replace(states=obs_states, actions=obs_actions)
            state, info = sweep(key_sweep, state, data, CONFIG)
            values = summaries(state, data)
            new_observation = rollout(key_data, state.log_policies, state.modes)
            return (state, new_observation), (values, info.accepted)

        _, (values, accepted) = jax.lax.scan(
            body, (state, observation), jax.random.split(key, num_iterations)
        )
        return values, jnp.sum(accepted, axis=0)

    return jax.vmap(one_chain)(keys, states, observations)


@pytest.fixture(scope="module", params=["default", pytest.param("long", marks=pytest.mark.slow)])
def samples(request):
    num_forward, num_chains, num_iterations = SIZES[request.param]
    keys = jax.random.split(jax.random.key(2024), num_forward + num_chains)
    states, observations, forward = forward_sample(keys)
    starts = jax.tree.map(lambda x: x[num_forward:], (states, observations))
    forward = {name: np.asarray(value[:num_forward], np.float64) for name, value in forward.items()}
    chain, accepted = successive_conditional(
        jax.random.split(jax.random.key(7), num_chains), *starts, num_iterations
    )
    chain = {name: np.asarray(value, np.float64) for name, value in chain.items()}
    return forward, chain, np.asarray(accepted)


def test_forward_sample_is_valid(samples):
    """Every forward draw has non-empty rows and modes in its rows (`simulate` rejects
    F with an empty row, which the model gives probability 0)."""
    forward, _, _ = samples
    assert np.all(forward["skills_of_trajectory_0"] >= 1)
    assert np.all(np.isfinite(forward["log_prob_modes"]))


def exact_forward_num_skills_law():
    """P(K⁺ = k) of the model's prior: γ ~ Gamma prior, F | γ the truncated slot-labelled IBP,
    conditioned on non-empty rows (enumeration of F, quadrature over γ)."""
    bits = np.array(list(itertools.product([0, 1], repeat=N * MAX_SKILLS)))
    features = bits.reshape(-1, N, MAX_SKILLS)
    features = features[features.any(axis=2).all(axis=1)]
    k_plus = features.any(axis=1).sum(axis=1)
    grid = np.linspace(1e-4, 8.0, 8000)
    prior = stats.gamma(CONFIG.mass_prior.shape, scale=1 / CONFIG.mass_prior.rate).pdf(grid)
    log_p = np.asarray(
        ibp_log_prob(jnp.asarray(features)[None], jnp.asarray(grid)[:, None], CONFIG.concentration),
        np.float64,
    )  # [G, M]
    log_z = np.asarray(
        ibp_truncated_log_normalizer(jnp.asarray(grid), CONFIG.concentration, N, MAX_SKILLS),
        np.float64,
    )
    weights = prior[:, None] * np.exp(log_p - log_z[:, None])
    law = np.bincount(k_plus, weights.sum(axis=0), minlength=MAX_SKILLS + 1)
    return law / law.sum()


def test_forward_number_of_skills_matches_exact_law(samples):
    """`simulate`'s draws of K⁺ follow the model's law (χ², p-value threshold 1e-3)."""
    forward, _, _ = samples
    law = exact_forward_num_skills_law()
    observed = np.bincount(forward["num_skills"].astype(int), minlength=MAX_SKILLS + 1)
    assert observed[0] == 0 and law[0] == 0
    observed, expected = observed[1:], law[1:] * observed.sum()
    while expected[-1] < 5:  # merge the sparse tail
        observed = np.append(observed[:-2], observed[-2:].sum())
        expected = np.append(expected[:-2], expected[-2:].sum())
    p_value = stats.chisquare(observed, expected).pvalue
    print("forward K+ law p-value", p_value)
    assert p_value > 1e-3


def test_every_move_is_exercised(samples):
    _, _, accepted = samples
    total = accepted.sum(axis=0)  # every move of `MOVES`, split and merge included
    assert np.all(total > 0), total


def test_successive_conditional_matches_forward(samples):
    forward, chain, _ = samples
    threshold = FAMILY_FALSE_ALARM / len(forward)
    report = {}
    for name, f in forward.items():
        c = chain[name]  # [chains, iterations]
        batches = c.reshape(c.shape[0], -1, BATCH).mean(axis=2).ravel()
        var_batch = batches.var(ddof=1) / batches.size
        ess = float(az.ess(c, method="bulk")) if c.std() > 0 else c.size
        var_ess = c.var(ddof=1) / ess
        var_chain = max(var_batch, var_ess)
        z = (f.mean() - c.mean()) / np.sqrt(f.var(ddof=1) / f.size + var_chain)
        p_value = 2 * stats.t.sf(abs(z), df=max(min(batches.size, ess) - 1, 1))
        report[name] = (
            round(float(f.mean()), 4),
            round(float(c.mean()), 4),
            round(float(z), 2),
            float(p_value),
            round(ess),
        )
    print("\n".join(f"{k}: {v}" for k, v in report.items()))
    failed = {name: r for name, r in report.items() if r[3] < threshold}
    assert not failed, failed
