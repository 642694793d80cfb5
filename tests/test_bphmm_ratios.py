"""The kernel's acceptance log-ratios equal differences of the NumPyro model's log joint.

Reference for a move on F (shared flip, birth, death) of trajectory i: the model's log
density (`model_log_joint`, i.e. `numpyro.infer.util.log_density` of `npbrs_model`) with
trajectory i's modes summed out by enumerating all K^T sequences (the other trajectories'
modes held fixed), differenced between the proposed and the current state, plus the move's
proposal terms, written here from the move's description (docs/design.md §7):

- a shared flip of f_ik is a deterministic, self-inverse proposal: no proposal term;
- a birth chooses "birth" w.p. p_birth(u, |f_i|) and a free slot w.p. 1/(K_max − K⁺); its
  reverse death chooses "death" w.p. p_death(u + 1, |f_i| + 1) and the dying skill w.p.
  1/(u + 1), with p_birth = 1 when no death is possible (u = 0 or |f_i| = 1), else 1/2;
- the "data" birth draws w* ~ q_i (the data-driven mixture) and its reverse death redraws the
  slot from the prior p0: the term log p0(w_old) − log q_i(w*) (the model's difference
  already holds log p0(w*) − log p0(w_old), so the total is log p0(w*) − log q_i(w*));
  a death with fresh prior draw w' has the inverse, log q_i(w_old) − log p0(w').

All comparisons are exact identities up to float32 rounding (tolerance 2e-3 on log scale,
on log joints of magnitude ~1e2). States are random: random F with shared, unique and free
slots, random η, w, z, hyperparameters, trajectories with padding.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from scipy.special import gammaln, logsumexp

from npbrs.bphmm import NPBRSConfig, NPBRSData, NPBRSState, log_joint, model_log_joint
from npbrs.bphmm.likelihood import (
    collapsed_log_joint,
    emission_log_likelihoods,
    emissions_log_likelihood,
    modes_log_prob,
    skill_log_policies,
    skill_tables,
    trajectory_log_marginal,
    transition_weights_log_prior,
)
from npbrs.bphmm.moves.birth_death import (
    _candidate_marginals,
    birth_death_log_ratio,
    birth_death_terms,
)
from npbrs.bphmm.moves.flips import flip_log_ratio
from npbrs.bphmm.moves.hyperparameters import modes_log_marginal
from npbrs.bphmm.moves.reward_proposal import draw_proposals, proposal_log_density
from npbrs.bphmm.slots import grow_slots
from npbrs.bphmm.state import GammaPrior
from npbrs.errors import InputError
from npbrs.rl.soft import SoftVIConfig
from ring_mdp import ring_mdp

pytestmark = pytest.mark.exact

NUM_STATES, NUM_ACTIONS, DIM = 3, 3, 2
N, T, K = 3, 4, 4
LENGTHS = np.array([4, 3, 2], np.int32)
NUM_RANDOM_STATES = 8
ATOL = 2e-3

BASE = dict(
    max_skills=K,
    concentration=1.3,
    mass_prior=GammaPrior(2.0, 1.5),
    alpha_prior=GammaPrior(1.5, 1.0),
    kappa_prior=GammaPrior(3.0, 0.5),
    reward_prior_std=1.2,
    soft_vi=SoftVIConfig(discount=0.6, inverse_temperature=1.5, tolerance=1e-6),
    reward_update="fixed",
    data_proposal_std=0.4,
)
CONFIGS = {
    "prior": NPBRSConfig(**BASE, birth_proposal="prior"),
    "data": NPBRSConfig(**BASE, birth_proposal="data"),
}


def make_data(rng) -> NPBRSData:
    states = rng.integers(0, NUM_STATES, (N, T + 1)).astype(np.int32)
    actions = rng.integers(0, NUM_ACTIONS, (N, T)).astype(np.int32)
    for i, length in enumerate(LENGTHS):  # padding as in Trajectories
        states[i, length + 1 :] = states[i, length]
        actions[i, length:] = 0
    num_pool = 5
    return NPBRSData(
        states=jnp.asarray(states),
        actions=jnp.asarray(actions),
        lengths=jnp.asarray(LENGTHS),
        frozen=jnp.zeros(N, bool),
        # any fixed pool makes q_i a fixed density; random centres, two per trajectory
        birth_pool=jnp.asarray(rng.normal(size=(num_pool, DIM)), jnp.float32),
        birth_sets=jnp.asarray(rng.integers(0, num_pool, (N, 2)), jnp.int32),
        mdp=ring_mdp(NUM_STATES),
        reward_features=jnp.asarray(rng.normal(size=(NUM_STATES, DIM)), jnp.float32),
    )


def random_features(rng):
    """bool[N, K], every row non-empty, usually with shared, unique and free slots."""
    while True:
        features = rng.random((N, K)) < 0.45
        if features.any(axis=1).all() and features.any(axis=0).sum() < K:
            return features


def random_modes(rng, features):
    modes = np.full((N, T), -1, np.int32)
    for i in range(N):
        modes[i, : LENGTHS[i]] = rng.choice(np.flatnonzero(features[i]), LENGTHS[i])
    return modes


def random_state(rng, data, config) -> NPBRSState:
    features = random_features(rng)
    weights = rng.normal(size=(K, DIM)).astype(np.float32)
    table, values = skill_tables(data, weights, config)
    return NPBRSState(
        features=jnp.asarray(features),
        transition_weights=jnp.asarray(rng.gamma(1.5, size=(N, K, K)) + 0.05, jnp.float32),
        modes=jnp.asarray(random_modes(rng, features)),
        reward_weights=jnp.asarray(weights),
        log_policies=table,
        soft_values=values,
        mass=jnp.float32(rng.uniform(0.5, 2.0)),
        alpha=jnp.float32(rng.uniform(0.5, 2.0)),
        kappa=jnp.float32(rng.uniform(0.5, 4.0)),
        log_joint=jnp.float32(0.0),
    )


# ------------------------------------------------------------------------------------------
# The reference: the model's log joint with trajectory i's modes enumerated out.

ALL_SEQUENCES = jnp.asarray(list(itertools.product(range(K), repeat=T)), jnp.int32)  # [K^T, T]


def enumerated_log_joint(state: NPBRSState, data: NPBRSData, config, i):
    """log Σ_{z_i} p_model(state with modes[i] = z_i); others' modes fixed.

    (`npbrs_model` does not read the sampler's ``birth_proposal``; normalising it shares one
    compilation between the two birth proposals.)
    """
    return _enumerated_log_joint(
        state, data, dataclasses.replace(config, birth_proposal="prior"), i
    )


@functools.partial(jax.jit, static_argnames="config")
def _enumerated_log_joint(state: NPBRSState, data: NPBRSData, config, i):
    """log Σ_{z_i} p_model(state with modes[i] = z_i); others' modes fixed.

    Sequences that differ only in the padding are the same z_i: each real sequence is
    counted K^(T − length_i) times, which is subtracted.
    """
    real = jnp.arange(T) < data.lengths[i]

    def one(z):
        z = jnp.where(real, z, -1)
        return model_log_joint(state._replace(modes=state.modes.at[i].set(z)), data, config)

    values = jax.vmap(one)(ALL_SEQUENCES)
    duplicates = (T - data.lengths[i]).astype(jnp.float32) * jnp.log(float(K))
    return jax.scipy.special.logsumexp(values) - duplicates


jit_flip_log_ratio = jax.jit(flip_log_ratio)
jit_birth_death_log_ratio = jax.jit(birth_death_log_ratio, static_argnames="config")
jit_log_joint = jax.jit(log_joint, static_argnames="config")
jit_model_log_joint = jax.jit(model_log_joint, static_argnames="config")


def p_birth(num_unique, row_size):
    """Move-type probability of a birth: 1 when no death is possible, else 1/2."""
    return 1.0 if (num_unique == 0 or row_size < 2) else 0.5


def log_q(weights, means, config):
    """The data-driven proposal, written out: 1/2 p0 + 1/2 mean_w N(mu_w, s^2 I)."""
    prior = stats.multivariate_normal(np.zeros(DIM), config.reward_prior_std**2).logpdf(weights)
    data_part = logsumexp(
        [stats.multivariate_normal(mu, config.data_proposal_std**2).logpdf(weights) for mu in means]
    ) - np.log(len(means))
    return np.logaddexp(prior, data_part) - np.log(2.0)


def log_p0(weights, config):
    return stats.multivariate_normal(np.zeros(DIM), config.reward_prior_std**2).logpdf(weights)


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(7)
    data = make_data(rng)
    states = [random_state(rng, data, CONFIGS["prior"]) for _ in range(NUM_RANDOM_STATES)]
    return data, states, rng


# ------------------------------------------------------------------------------------------
# The log joint itself.


def independent_log_joint(state: NPBRSState, data: NPBRSData, config: NPBRSConfig) -> float:
    """The log joint of docs/design.md §7 written out in NumPy (emission table from the state)."""
    f = np.asarray(state.features)
    eta = np.asarray(state.transition_weights, np.float64)
    z, w = np.asarray(state.modes), np.asarray(state.reward_weights, np.float64)
    table = np.asarray(state.log_policies, np.float64)
    gamma, alpha, kappa = (float(state.mass), float(state.alpha), float(state.kappa))
    c = config.concentration
    total = 0.0
    for value, prior in (
        (gamma, config.mass_prior),
        (alpha, config.alpha_prior),
        (kappa, config.kappa_prior),
    ):
        total += stats.gamma(prior.shape, scale=1 / prior.rate).logpdf(value)
    m = f.sum(axis=0)
    k_plus = int((m > 0).sum())
    harmonic = sum(c / (c + n - 1) for n in range(1, N + 1))
    total += (
        k_plus * np.log(gamma * c)
        - gamma * harmonic
        + sum(gammaln(mk) + gammaln(N - mk + c) - gammaln(N + c) for mk in m if mk > 0)
        + gammaln(K - k_plus + 1)
        - gammaln(K + 1)
    )
    total += stats.gamma(alpha + kappa * np.eye(K)).logpdf(eta).sum()
    total += stats.norm(0, config.reward_prior_std).logpdf(w).sum()
    states, actions = np.asarray(data.states), np.asarray(data.actions)
    for i in range(N):
        idx = np.flatnonzero(f[i])
        total -= np.log(len(idx))
        for t in range(1, LENGTHS[i]):
            j, k = z[i, t - 1], z[i, t]
            total += np.log(eta[i, j, k] / eta[i, j, idx].sum())
        total += sum(table[states[i, t], actions[i, t], z[i, t]] for t in range(LENGTHS[i]))
    return total


def test_log_joint_equals_model_log_joint(problem):
    data, states, _ = problem
    fixed = NPBRSConfig(**{**BASE, "fixed_mass": 0.8, "fixed_kappa": 2.0})
    for config in (CONFIGS["prior"], fixed):
        for state in states:
            if config is fixed:
                state = state._replace(mass=jnp.float32(0.8), kappa=jnp.float32(2.0))
            expected = float(jit_model_log_joint(state, data, config))
            assert float(jit_log_joint(state, data, config)) == pytest.approx(expected, abs=ATOL)
    for state in states:
        assert float(jit_model_log_joint(state, data, CONFIGS["prior"])) == pytest.approx(
            independent_log_joint(state, data, CONFIGS["prior"]), abs=ATOL
        )


def model_collapsed_log_joint(state, data, config) -> float:
    """The model's log joint with log p(eta) + log p(z | eta) replaced by the Polya-urn
    log p(z | F, alpha, kappa), minus the unused slots' reward prior."""
    used = np.asarray(state.features).any(axis=0)
    w = np.asarray(state.reward_weights, np.float64)[~used] / config.reward_prior_std
    unused_prior = float(
        np.sum(-0.5 * w**2 - np.log(config.reward_prior_std) - 0.5 * np.log(2 * np.pi))
    )
    eta_terms = float(
        transition_weights_log_prior(state.transition_weights, state.alpha, state.kappa)
        + jnp.sum(
            modes_log_prob(state.modes, state.features, state.transition_weights, data.lengths)
        )
    )
    urn = polya_urn_log_prob(
        np.asarray(state.modes),
        np.asarray(state.features),
        np.asarray(data.lengths),
        float(state.alpha),
        float(state.kappa),
        state.features.shape[1],
    )
    return float(jit_model_log_joint(state, data, config)) - eta_terms + urn - unused_prior


def test_collapsed_log_joint_integrates_eta_out_and_drops_the_padding(problem):
    """The recorded score: the model's log joint with log p(eta) + log p(z | eta) replaced
    by the Polya-urn log p(z | F, alpha, kappa), minus the unused slots' reward prior; and
    it does not move when eta does."""
    data, states, _ = problem
    config = CONFIGS["prior"]
    rng = np.random.default_rng(5)
    for state in states:
        expected = model_collapsed_log_joint(state, data, config)
        got = collapsed_log_joint(state, data, config)
        assert float(got) == pytest.approx(expected, abs=ATOL)
        other = state._replace(
            transition_weights=jnp.asarray(
                rng.gamma(0.3, size=state.transition_weights.shape) + 1e-30, jnp.float32
            )
        )
        assert float(collapsed_log_joint(other, data, config)) == pytest.approx(
            float(got), abs=1e-4
        )


def test_enumeration_matches_forward_algorithm(problem):
    """Sanity of the reference: enumerating z_i equals swapping trajectory i's mode and
    emission terms of the model's log joint for its forward-algorithm marginal."""
    data, states, _ = problem
    config = CONFIGS["prior"]
    for state in states[:3]:
        ll = emission_log_likelihoods(state.log_policies, data.states, data.actions)
        modes_terms = modes_log_prob(
            state.modes, state.features, state.transition_weights, data.lengths
        )
        emission_terms = emissions_log_likelihood(state.log_policies, data, state.modes)
        total = float(jit_model_log_joint(state, data, config))
        for i in range(N):
            marginal = trajectory_log_marginal(
                ll[i], state.transition_weights[i], state.features[i], data.lengths[i]
            )
            expected = total - float(modes_terms[i] + emission_terms[i]) + float(marginal)
            assert float(enumerated_log_joint(state, data, config, i)) == pytest.approx(
                expected, abs=ATOL
            )


# ------------------------------------------------------------------------------------------
# Shared flips.


def test_flip_log_ratio_matches_model(problem):
    data, states, _ = problem
    config = CONFIGS["prior"]
    checked = {True: 0, False: 0}
    for state in states:
        features = np.asarray(state.features)
        ll = emission_log_likelihoods(state.log_policies, data.states, data.actions)
        for i, k in itertools.product(range(N), range(K)):
            log_ratio, eligible, _ = jit_flip_log_ratio(
                state.features,
                state.transition_weights[i],
                ll[i],
                data.lengths[i],
                i,
                k,
                config.concentration,
            )
            others = features[:, k].sum() - features[i, k]
            expected_eligible = others > 0 and not (features[i, k] and features[i].sum() == 1)
            assert bool(eligible) == expected_eligible, (i, k, features)
            if not expected_eligible:
                continue
            flipped = state._replace(features=state.features.at[i, k].set(not features[i, k]))
            expected = float(enumerated_log_joint(flipped, data, config, i)) - float(
                enumerated_log_joint(state, data, config, i)
            )
            assert float(log_ratio) == pytest.approx(expected, abs=ATOL), (i, k, features)
            checked[bool(features[i, k])] += 1
    assert checked[True] >= 5 and checked[False] >= 5, checked


# ------------------------------------------------------------------------------------------
# Birth and death.


@pytest.mark.parametrize("proposal", ["prior", "data"])
def test_birth_death_log_ratio_matches_model(problem, proposal):
    data, states, rng = problem
    config = CONFIGS[proposal]
    checked = {"birth": 0, "death": 0}
    for state in states:
        features = np.asarray(state.features)
        weights = np.asarray(state.reward_weights)
        counts = features.sum(axis=0)
        k_plus = int((counts > 0).sum())
        for i in range(N):
            unique = np.flatnonzero(features[i] & (counts == 1))
            u, row_size = len(unique), int(features[i].sum())
            means = np.asarray(data.birth_pool)[np.asarray(data.birth_sets)[i]]
            current = float(enumerated_log_joint(state, data, config, i))
            moves = [(True, slot) for slot in np.flatnonzero(counts == 0)]
            if u >= 1 and row_size >= 2:
                moves += [(False, slot) for slot in unique]
            for is_birth, slot in moves:
                if proposal == "data":
                    new_w = rng.normal(size=DIM).astype(np.float32)  # w* (birth) or w' (death)
                else:
                    new_w = weights[slot]
                column = skill_log_policies(data, new_w[None], config)[..., 0]
                ratio = jit_birth_death_log_ratio(
                    state, data, config, i, jnp.bool_(is_birth), slot, jnp.asarray(new_w), column
                )
                proposed = state._replace(
                    features=state.features.at[i, slot].set(is_birth),
                    reward_weights=state.reward_weights.at[slot].set(new_w),
                )
                model_difference = float(enumerated_log_joint(proposed, data, config, i)) - current
                if is_birth:
                    proposal_terms = (
                        np.log(1 - p_birth(u + 1, row_size + 1))
                        - np.log(u + 1)
                        - np.log(p_birth(u, row_size))
                        + np.log(K - k_plus)
                    )
                    if proposal == "data":
                        proposal_terms += log_p0(weights[slot], config) - log_q(
                            new_w, means, config
                        )
                else:
                    proposal_terms = (
                        np.log(p_birth(u - 1, row_size - 1))
                        - np.log(K - k_plus + 1)
                        - np.log(1 - p_birth(u, row_size))
                        + np.log(u)
                    )
                    if proposal == "data":
                        proposal_terms += log_q(weights[slot], means, config) - log_p0(
                            new_w, config
                        )
                expected = model_difference + proposal_terms
                assert float(ratio) == pytest.approx(expected, abs=ATOL), (
                    proposal,
                    is_birth,
                    i,
                    slot,
                    features,
                )
                checked["birth" if is_birth else "death"] += 1
    assert checked["birth"] >= 5 and checked["death"] >= 5, checked


def test_birth_proposal_log_density_is_the_stated_mixture(problem):
    data, _, rng = problem
    config = CONFIGS["data"]
    means = np.asarray(data.birth_pool)[np.asarray(data.birth_sets)[0]]
    for _ in range(10):
        w = rng.normal(scale=1.5, size=DIM).astype(np.float32)
        value = jax.jit(proposal_log_density, static_argnames="config")(
            jnp.asarray(w), jnp.asarray(means), config
        )
        assert float(value) == pytest.approx(log_q(w, means, config), abs=1e-4)


def test_birth_proposal_draws_follow_its_density(problem):
    """The data-driven birth draws w* from the q_i whose density the ratio uses.

    KS test of each coordinate against the mixture's marginal CDF; 4000 draws; p-value
    threshold 1e-3 per coordinate, a false-alarm rate <= 0.2% for the test.
    """
    data, _, _ = problem
    config = CONFIGS["data"]
    means = data.birth_pool[data.birth_sets[0]]
    keys = jax.random.split(jax.random.key(11), 4000)
    # the sampler's batched draw, for proposer 0 (trajectory 0's proposal set)
    draws = np.asarray(
        jax.jit(
            jax.vmap(
                lambda key: draw_proposals(key, data.birth_pool, data.birth_sets[:1], config)[0][0]
            )
        )(keys)
    )
    means = np.asarray(means)
    for d in range(DIM):

        def cdf(x, d=d):
            data_part = np.mean(
                [stats.norm(mu[d], config.data_proposal_std).cdf(x) for mu in means], axis=0
            )
            return 0.5 * stats.norm(0, config.reward_prior_std).cdf(x) + 0.5 * data_part

        assert stats.kstest(draws[:, d], cdf).pvalue > 1e-3


def test_grow_slots_gives_a_state_of_the_larger_model(problem):
    """A K_max re-pad keeps every value, adds unused slots, and the padded state's log joint
    (the recorded, collapsed score) and its log-policy cache are those of the larger NumPyro
    model."""
    data, states, _ = problem
    config = CONFIGS["prior"]
    larger = dataclasses.replace(config, max_skills=K + 3)
    for index, state in enumerate(states[:3]):
        grown = grow_slots(jax.random.key(index), state, data, larger)
        np.testing.assert_array_equal(grown.features[:, :K], state.features)
        assert not np.asarray(grown.features[:, K:]).any()
        np.testing.assert_array_equal(grown.transition_weights[:, :K, :K], state.transition_weights)
        assert np.all(np.asarray(grown.transition_weights) > 0)
        np.testing.assert_array_equal(grown.reward_weights[:K], state.reward_weights)
        np.testing.assert_array_equal(grown.modes, state.modes)
        np.testing.assert_allclose(
            grown.log_policies, skill_log_policies(data, grown.reward_weights, larger), atol=1e-5
        )
        expected = model_collapsed_log_joint(grown, data, larger)
        assert float(grown.log_joint) == pytest.approx(expected, abs=ATOL)
    with pytest.raises(InputError, match="shrink"):
        grow_slots(jax.random.key(0), states[0], data, dataclasses.replace(config, max_skills=2))


@pytest.mark.parametrize("proposal", ["prior", "data"])
def test_batched_birth_death_candidates_equal_the_ratio_function(problem, proposal):
    """The move's up-front marginals give the same log rho as `birth_death_log_ratio`: with
    prior births the slot's own weights, with data births each proposer's own w*."""
    data, states, rng = problem
    config = CONFIGS[proposal]
    for state in states[:4]:
        counts = np.asarray(state.features).sum(axis=0)
        unique = np.asarray(state.features) & (counts == 1)
        dying = np.argmax(unique, axis=1)
        # The proposers in a shuffled order, so positions p differ from trajectories i.
        proposers = np.array([2, 0, 1])
        born = born_columns = None
        if proposal == "data":
            born = rng.normal(size=(len(proposers), DIM)).astype(np.float32)
            born_columns = skill_tables(data, born, config)[0]  # [S, A, P]
        current, births, deaths = jax.jit(_candidate_marginals)(
            state, data, jnp.asarray(proposers), born_columns, jnp.asarray(dying[proposers])
        )
        for p, i in enumerate(proposers):
            for slot, is_birth in [(j, True) for j in np.flatnonzero(counts == 0)] + (
                [(int(dying[i]), False)] if unique[i].any() and state.features[i].sum() > 1 else []
            ):
                weights, column = state.reward_weights[slot], state.log_policies[..., slot]
                if proposal == "data" and is_birth:
                    weights, column = born[p], born_columns[..., p]
                expected = jit_birth_death_log_ratio(
                    state, data, config, i, is_birth, slot, weights, column
                )
                candidate = births[p, slot] if is_birth else deaths[p]
                terms = birth_death_terms(state, data, config, i, is_birth, slot, weights)
                got = float(candidate - current[p] + terms)
                assert got == pytest.approx(float(expected), abs=ATOL)


def polya_urn_log_prob(modes, features, lengths, alpha, kappa, num_skills=K) -> float:
    """log p(z | F, alpha, kappa), eta integrated out, as a Polya urn: the t-th transition
    out of j goes to k w.p. (a_jk + n_jk so far) / (A_j + n_j so far), a_jk = alpha +
    kappa [j = k] over f_i; z_i0 is uniform on f_i."""
    total = 0.0
    for i in range(modes.shape[0]):
        active = np.flatnonzero(features[i])
        counts = np.zeros((num_skills, num_skills))
        total -= np.log(len(active))
        for t in range(1, int(lengths[i])):
            j, k = modes[i, t - 1], modes[i, t]
            a = alpha + kappa * (active == j)
            total += np.log((a[active == k][0] + counts[j, k]) / (a.sum() + counts[j].sum()))
            counts[j, k] += 1
    return total


def test_modes_log_marginal_is_the_polya_urn(problem):
    data, states, _ = problem
    for state in states:
        expected = polya_urn_log_prob(
            np.asarray(state.modes),
            np.asarray(state.features),
            LENGTHS,
            float(state.alpha),
            float(state.kappa),
        )
        value = jax.jit(modes_log_marginal)(
            state.modes, state.features, data.lengths, state.alpha, state.kappa
        )
        assert float(value) == pytest.approx(expected, abs=1e-4)
