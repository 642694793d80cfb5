"""`NPBRSKernel` under `numpyro.infer.MCMC`: fixed shapes, chains, diagnostics, bad input.

- Shapes stay fixed through births and deaths: the sweep is traced (hence compiled) once per
  configuration: the trace count of `sweep` over a 4-chain sequential run in which births
  and deaths are accepted is 1, and a vectorized run adds at most one more trace.
- A 4-chain run on prior-predictive data of a 3-skill model (`simulate` with the features
  pinned to 3 active skills), with the default sampler settings (MAP reward steps,
  data-driven births, every hyperparameter sampled), completes through
  ``chain_method="sequential"`` (latents recorded) and ``"vectorized"`` (not recorded),
  with the same draws; per-move counts are in ``get_extra_fields()["info"]``.
- NumPyro's and ArviZ's standard calls: ``az.from_numpyro`` reads the chain's recorded
  per-trajectory log-likelihood, with or without ``record_latents``, equal to the model's
  log-likelihood (`numpyro.infer.log_likelihood`) on the recorded states, and `az.loo`
  runs on it; ``print_summary()`` works; `Predictive` gives prior- and posterior-predictive
  demonstrations that are valid rollouts of the MDP from the demonstrated start states.
- Bad input raises `InputError` with a message saying what is valid.

(numpyro note, not an npbrs matter: with ``progress_bar=False`` numpyro's sequential
`fori_collect` wraps its loop in a fresh ``jax.jit`` per chain and recompiles the whole
sampling loop once per chain even though the sweep itself is traced once; with the progress
bar on, the loop body is jitted once. The runs here keep the progress bar on.)
"""

from __future__ import annotations

import contextlib
import io
import warnings

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import pytest

import npbrs.bphmm.kernel as kernel_module
from npbrs.bphmm import (
    MOVES,
    GammaPrior,
    NPBRSConfig,
    NPBRSKernel,
    initial_state,
    npbrs_model,
    prepare_data,
    simulate,
)
from npbrs.errors import InputError
from npbrs.rl.soft import SoftVIConfig
from npbrs.rl.trajectories import Trajectories, trajectories_from_lists
from ring_mdp import ring_mdp

NUM_STATES, N, T, MAX_SKILLS = 4, 4, 12, 5
NUM_CHAINS, NUM_WARMUP, NUM_SAMPLES = 4, 10, 20
# Default sampler settings ("map" rewards, "data" births, sampled γ, α, κ) on a small problem.
CONFIG = NPBRSConfig(
    max_skills=MAX_SKILLS,
    soft_vi=SoftVIConfig(discount=0.5, inverse_temperature=1.0, tolerance=1e-6),
    map_steps=3,
    data_window=5,
)
# Three active skills: slots 0, 1, 2 (shared between trajectories), slots 3, 4 free.
FEATURES = np.array([[1, 1, 0, 0, 0], [0, 1, 1, 0, 0], [1, 0, 1, 0, 0], [1, 1, 1, 0, 0]], bool)


MDP = ring_mdp(NUM_STATES, max_steps=20)
REWARD_FEATURES = np.eye(NUM_STATES, dtype=np.float32)


@pytest.fixture(scope="module")
def demonstrations():
    # Prior-predictive data with F pinned to 3 skills. The hyperparameters and transition
    # weights are also pinned, to draws from their Gamma priors made here (each Gamma site
    # inside `simulate` costs seconds of compilation on CPU); z, w and the rollouts come
    # from `simulate`.
    rng = np.random.default_rng(0)
    mass, alpha, kappa = (
        rng.gamma(p.shape) / p.rate
        for p in (CONFIG.mass_prior, CONFIG.alpha_prior, CONFIG.kappa_prior)
    )
    eta = rng.gamma(alpha + kappa * np.eye(MAX_SKILLS), size=(N, MAX_SKILLS, MAX_SKILLS))
    sites = {
        "features": FEATURES,
        "mass": np.float32(mass),
        "alpha": np.float32(alpha),
        "kappa": np.float32(kappa),
        "transition_weights": eta.astype(np.float32),
    }
    trajectories, truth = simulate(
        jax.random.key(0), MDP, REWARD_FEATURES, CONFIG, N, T, sites=sites
    )
    data = prepare_data(jax.random.key(1), trajectories, MDP, REWARD_FEATURES, CONFIG)
    return trajectories, truth, data


@pytest.fixture(scope="module")
def runs(demonstrations):
    """Sequential (latents recorded) and vectorized (not) 4-chain runs, with the number of
    times `sweep` was traced."""
    _, _, data = demonstrations
    traces = []
    original = kernel_module.sweep

    def counting_sweep(*args, **kwargs):
        traces.append(1)  # runs only while JAX traces the sweep
        return original(*args, **kwargs)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(kernel_module, "sweep", counting_sweep)
        results = {}
        for method in ("sequential", "vectorized"):
            kernel = NPBRSKernel(data, CONFIG, record_latents=method == "sequential")
            mcmc = numpyro.infer.MCMC(
                kernel,
                num_warmup=NUM_WARMUP,
                num_samples=NUM_SAMPLES,
                num_chains=NUM_CHAINS,
                chain_method=method,
                progress_bar=method == "sequential",
            )
            with warnings.catch_warnings():
                # numpyro donates the vmapped loop's buffers, which XLA:CPU cannot reuse
                warnings.filterwarnings(
                    "ignore", "Some donated buffers were not usable", UserWarning
                )
                mcmc.run(jax.random.key(3))
            results[method] = (mcmc, len(traces))
    return results


def test_simulated_data_has_three_skills(demonstrations):
    trajectories, truth, data = demonstrations
    np.testing.assert_array_equal(np.asarray(truth["features"]), FEATURES)
    modes = np.asarray(truth["modes"])
    assert np.all(FEATURES[np.arange(N)[:, None], modes])  # every mode in its row
    assert data.states.shape == (N, T + 1) and data.birth_pool.shape[1] == NUM_STATES


def test_sweep_is_traced_once_per_configuration(runs):
    mcmc, traces_sequential = runs["sequential"]
    _, traces_total = runs["vectorized"]
    info = mcmc.get_extra_fields()["info"]
    accepted = np.asarray(info.accepted).sum(axis=0)
    # births and deaths were accepted (K+ changed), yet the sweep was traced once for all
    # 4 sequential chains; the vectorized run batches that same trace (1) or retraces once (2)
    assert accepted[MOVES.index("birth")] > 0 and accepted[MOVES.index("death")] > 0, accepted
    assert traces_sequential == 1
    assert traces_total in (1, 2)


@pytest.mark.parametrize("method", ["sequential", "vectorized"])
def test_four_chain_run(runs, method):
    mcmc, _ = runs[method]
    samples = mcmc.get_samples(group_by_chain=True)
    assert samples["log_joint"].shape == (NUM_CHAINS, NUM_SAMPLES)
    assert np.all(np.isfinite(np.asarray(samples["log_joint"])))
    if method == "sequential":
        assert samples["features"].shape == (NUM_CHAINS, NUM_SAMPLES, N, MAX_SKILLS)
        assert np.all(np.asarray(samples["features"]).any(axis=-1))  # rows stay non-empty
    else:
        assert "features" not in samples
    num_skills = np.asarray(samples["num_skills"])
    assert np.all((num_skills >= 1) & (num_skills <= MAX_SKILLS))
    # the chains differ (each has its own random stream)
    assert len({np.asarray(samples["log_joint"][c]).tobytes() for c in range(NUM_CHAINS)}) > 1
    info = mcmc.get_extra_fields(group_by_chain=True)["info"]
    proposed, accepted = np.asarray(info.proposed), np.asarray(info.accepted)
    assert proposed.shape == accepted.shape == (NUM_CHAINS, NUM_SAMPLES, len(MOVES))
    assert np.all((0 <= accepted) & (accepted <= proposed))
    per_sweep = dict(zip(MOVES, proposed[0, 0], strict=True))
    assert per_sweep["modes"] == N and per_sweep["transitions"] == N
    assert per_sweep["birth"] + per_sweep["death"] + int(info.births_blocked[0, 0]) == N
    assert np.all(proposed[..., MOVES.index("alpha")] == 1)  # sampled: one MH step a sweep
    # the stacked counts are the named moves' in MOVES order
    assert tuple(info.moves) == MOVES
    np.testing.assert_array_equal(
        np.asarray(info.death.accepted), accepted[..., MOVES.index("death")]
    )


def test_arviz_reads_the_run(runs):
    mcmc, _ = runs["sequential"]
    idata = az.from_numpyro(mcmc, log_likelihood=False)
    posterior = idata.posterior
    assert {"log_joint", "num_skills"} <= set(posterior.data_vars)
    assert posterior["log_joint"].shape == (NUM_CHAINS, NUM_SAMPLES)
    assert posterior["num_skills"].shape == (NUM_CHAINS, NUM_SAMPLES)


def test_vectorized_chains_equal_sequential_chains(runs):
    sequential = runs["sequential"][0].get_samples(group_by_chain=True)
    vectorized = runs["vectorized"][0].get_samples(group_by_chain=True)
    for name in ("num_skills", "skills_per_trajectory", "segments_per_trajectory"):
        np.testing.assert_array_equal(vectorized[name], sequential[name])
    np.testing.assert_allclose(vectorized["log_joint"], sequential["log_joint"], rtol=1e-5)


LATENTS = ("mass", "alpha", "kappa", "features", "transition_weights", "reward_weights")


def test_arviz_log_likelihood_is_the_chains_with_or_without_latents(runs, demonstrations):
    data = demonstrations[2]
    with_latents, without = runs["sequential"][0], runs["vectorized"][0]
    recorded = np.asarray(with_latents.get_samples(group_by_chain=True)["log_likelihood"])
    assert recorded.shape == (NUM_CHAINS, NUM_SAMPLES, N)
    for mcmc in (with_latents, without):
        idata = az.from_numpyro(mcmc)
        np.testing.assert_allclose(idata.log_likelihood["actions"].values, recorded, rtol=1e-6)
        assert idata.log_likelihood["actions"].dims == ("chain", "draw", "trajectory")
        np.testing.assert_array_equal(idata.observed_data["actions"].values, data.actions)
    # the model's own log-likelihood on the recorded states (modes summed out; seeded: the
    # modes are not substituted, and the observed site does not read them)
    samples = with_latents.get_samples()
    states = {name: samples[name] for name in LATENTS}
    states["features"] = states["features"].astype(bool)
    model = numpyro.infer.log_likelihood(
        numpyro.handlers.seed(npbrs_model, 0), states, data, CONFIG
    )["actions"]
    np.testing.assert_allclose(
        np.asarray(model).reshape(recorded.shape), recorded, rtol=1e-5, atol=1e-4
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Pareto k warnings on a short run
        loo = az.loo(az.from_numpyro(without), pointwise=True)
    assert np.isfinite(loo.elpd_loo) and loo.loo_i.shape == (N,)


def test_print_summary_runs(runs):
    out = io.StringIO()
    with contextlib.redirect_stdout(out), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # constant sites: n_eff is NaN
        runs["sequential"][0].print_summary()
    assert "log_joint" in out.getvalue() and "features[0,0]" in out.getvalue()


def assert_valid_rollouts(draws, data):
    states, actions = np.asarray(draws["states"]), np.asarray(draws["actions"])
    assert states.shape[1:] == (N, T + 1) and actions.shape[1:] == (N, T)
    np.testing.assert_array_equal(
        states[:, :, 0], np.broadcast_to(data.states[:, 0], states[:, :, 0].shape)
    )
    next_states = np.asarray(MDP.next_states)[states[:, :, :-1], actions, 0]
    np.testing.assert_array_equal(states[:, :, 1:], next_states)  # the ring is deterministic
    assert np.all((actions >= 0) & (actions < 3))


def test_predictive_gives_prior_and_posterior_demonstrations(runs, demonstrations):
    data = demonstrations[2]
    prior = numpyro.infer.Predictive(npbrs_model, num_samples=4)(
        jax.random.key(5), data, CONFIG, predictive=True
    )
    assert {"states", "actions", "modes", "features"} <= set(prior)
    # (a prior draw of F with an empty row has probability 0 under the model: `simulate`
    # rejects it; Predictive draws ancestrally, so such draws are left out here)
    valid = np.asarray(prior["features"]).any(axis=-1).all(axis=-1)
    assert_valid_rollouts({k: prior[k][valid] for k in ("states", "actions")}, data)
    samples = runs["sequential"][0].get_samples()
    posterior = {name: samples[name] for name in LATENTS + ("modes",)}
    posterior["features"] = posterior["features"].astype(bool)
    replicated = numpyro.infer.Predictive(npbrs_model, posterior_samples=posterior)(
        jax.random.key(6), data, CONFIG, predictive=True
    )
    assert replicated["actions"].shape == (NUM_CHAINS * NUM_SAMPLES, N, T)
    assert_valid_rollouts(replicated, data)


# ------------------------------------------------------------------------------------------
# Bad input.


def padded(states, actions, lengths):
    n, t = np.shape(actions)
    return Trajectories(
        jnp.asarray(states, jnp.int32),
        jnp.asarray(actions, jnp.int32),
        jnp.zeros((n, t)),
        jnp.asarray(lengths, jnp.int32),
        jnp.full((n, t), -1, jnp.int32),
    )


PRIOR_CONFIG = NPBRSConfig(max_skills=3, birth_proposal="prior")


@pytest.mark.parametrize(
    "states, actions, lengths, message",
    [
        ([[0, 1, 7]], [[0, 1]], [2], "state ids must lie in"),
        ([[0, -1, 2]], [[0, 1]], [2], "state ids must lie in"),
        ([[0, 1, 2]], [[0, 3]], [2], "action ids must lie in"),
        ([[0, 1, 2], [0, 0, 0]], [[0, 1], [0, 0]], [2, 0], "empty"),
    ],
)
def test_bad_trajectories(states, actions, lengths, message):
    with pytest.raises(InputError, match=message):
        prepare_data(
            jax.random.key(0), padded(states, actions, lengths), MDP, REWARD_FEATURES, PRIOR_CONFIG
        )


def test_empty_trajectory_from_lists():
    with pytest.raises(InputError, match="empty"):
        trajectories_from_lists([np.array([0, 1]), np.array([2])], [np.array([0]), np.array([])])


@pytest.mark.parametrize(
    "settings, message",
    [
        (dict(concentration=0.0), "concentration must be positive"),
        (dict(concentration=-1.0), "concentration must be positive"),
        (dict(fixed_mass=0.0), "fixed_mass must be positive"),
        (dict(fixed_alpha=-2.0), "fixed_alpha must be positive"),
        (dict(fixed_kappa=float("inf")), "fixed_kappa must be positive and finite"),
        (dict(reward_prior_std=0.0), "reward_prior_std must be positive"),
        (dict(max_skills=0), "max_skills"),
        (dict(reward_update="gibbs"), "reward_update must be one of map, mala, fixed"),
        (dict(birth_proposal="uniform"), "birth_proposal must be 'prior' or 'data'"),
    ],
)
def test_bad_config(settings, message):
    with pytest.raises(InputError, match=message):
        NPBRSConfig(**settings)


@pytest.mark.parametrize("shape, rate", [(0.0, 1.0), (1.0, 0.0), (-1.0, 1.0)])
def test_bad_gamma_prior(shape, rate):
    with pytest.raises(InputError, match="shape > 0 and rate > 0"):
        GammaPrior(shape, rate)


def test_non_finite_reward_features():
    trajectories = padded([[0, 1, 2]], [[0, 1]], [2])
    features = REWARD_FEATURES.copy()
    features[1, 2] = np.nan
    with pytest.raises(InputError, match="reward_features must be finite"):
        prepare_data(jax.random.key(0), trajectories, MDP, features, PRIOR_CONFIG)
    with pytest.raises(InputError, match="reward_features must have shape"):
        prepare_data(jax.random.key(0), trajectories, MDP, REWARD_FEATURES[:2], PRIOR_CONFIG)


def test_non_finite_reward_weights():
    data = prepare_data(
        jax.random.key(0), padded([[0, 1, 2]], [[0, 1]], [2]), MDP, REWARD_FEATURES, PRIOR_CONFIG
    )
    weights = np.zeros((3, NUM_STATES), np.float32)
    weights[0, 0] = np.inf
    with pytest.raises(InputError, match="reward_weights must be finite"):
        initial_state(jax.random.key(0), data, PRIOR_CONFIG, reward_weights=weights)
    with pytest.raises(InputError, match="every row non-empty"):
        initial_state(
            jax.random.key(0),
            data,
            PRIOR_CONFIG,
            features=np.zeros((1, 3), bool),
            reward_weights=np.zeros((3, NUM_STATES), np.float32),
        )
