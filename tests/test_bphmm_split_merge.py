"""The split-merge move alone against the exact posterior of a problem small enough to
enumerate.

N = 3 trajectories of 3 steps on the 3-state ring, K_max = 3, hyperparameters fixed. Three
rows (not the two of `test_bphmm_posterior`) so that a split's allocation of rows other
than the anchors' is exercised whichever way the anchors fall.

**Design.** Chains start from exact posterior draws of (F, z) (η from its exact
conditional, and with the data-driven proposal each active skill's reward from its exact
conditional on the quadrature grid); each applies ``split_merge_per_sweep`` = 12
split-or-merge proposals and nothing else. If the move leaves the posterior invariant the
final states are again independent exact draws, so the χ² tests are exact (no
autocorrelation or burn-in). Statistics: F (slot-labelled), K⁺, each row f_i and each
trajectory's modes z_i (8 χ² tests), plus, with the data-driven proposal, a KS test of the
active rewards' PIT values (`test_bphmm_posterior.reward_pit_values`' idea): 17 tests over
the two scenarios, each at p > 2e-4, a family-wise false-alarm rate <= 0.34%.

Scenarios: ``prior slots`` (each slot its own fixed reward; a split uses the free slot's,
as the product space does), at concentration 2.5 and mass 0.6 so that an IBP term taken at
c = 1 or gamma = 1 moves the marginals; ``data proposal`` (a split draws w_b from anchor j's
q_j; one reward feature, rewards integrated by quadrature), c = 0.5, gamma = 1.2.
"""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from scipy.special import logsumexp

from npbrs.bphmm import NPBRSData
from npbrs.bphmm.likelihood import (
    emissions_log_likelihood,
    log_joint,
    modes_log_prob,
    skill_log_policies,
)
from npbrs.bphmm.moves import split_merge
from npbrs.bphmm.moves.split_merge import split_merge_log_ratio
from ring_mdp import ring_mdp
from test_bphmm_posterior import (
    ALPHA,
    KAPPA,
    LINE_FEATURE,
    MAX_SKILLS,
    REWARD_WEIGHTS,
    Evidence,
    Scenario,
    base_config,
    batched_state,
    chi_square_p_value,
    encode,
    exact_posterior,
    reward_pit_values,
    stationary_states,
)

pytestmark = pytest.mark.exact

P_THRESHOLD = 2e-4  # per test; 17 tests -> family-wise false-alarm rate <= 0.34%
PROPOSALS = 12
NUM_CHAINS = 40000  # enough to catch a launch that reads w_b (p ~ 1e-6; at 4000 it passed)

STATES = np.array([[0, 1, 2, 0], [1, 1, 0, 0], [2, 2, 1, 1]], np.int32)
ACTIONS = np.array([[2, 2, 2], [1, 0, 1], [1, 0, 1]], np.int32)
# Each trajectory's data-driven proposal is centred on its own window fit.
BIRTH_POOL = np.array([[1.0], [2.0], [-1.5]], np.float32)

SCENARIOS = {
    "prior slots": Scenario(
        base_config(concentration=2.5, fixed_mass=0.6, split_merge_per_sweep=PROPOSALS)
    ),
    "data proposal": Scenario(
        base_config(
            concentration=0.5,
            fixed_mass=1.2,
            birth_proposal="data",
            data_proposal_std=0.3,
            split_merge_per_sweep=PROPOSALS,
        ),
        data_driven=True,
    ),
}


def make_data(data_driven: bool) -> NPBRSData:
    n = STATES.shape[0]
    return NPBRSData(
        states=jnp.asarray(STATES),
        actions=jnp.asarray(ACTIONS),
        lengths=jnp.full(n, ACTIONS.shape[1], jnp.int32),
        frozen=jnp.zeros(n, bool),
        birth_pool=jnp.asarray(
            BIRTH_POOL if data_driven else np.zeros((1, MAX_SKILLS)), jnp.float32
        ),
        birth_sets=jnp.asarray(
            np.arange(n)[:, None] if data_driven else np.zeros((n, 1)), jnp.int32
        ),
        mdp=ring_mdp(),
        reward_features=jnp.asarray(LINE_FEATURE if data_driven else np.eye(3), jnp.float32),
    )


@functools.cache
def problem(name: str):
    scenario = SCENARIOS[name]
    data = make_data(scenario.data_driven)
    table = (
        None
        if scenario.data_driven
        else np.asarray(skill_log_policies(data, REWARD_WEIGHTS, scenario.config))
    )
    evidence = Evidence(scenario, table)
    return (data, evidence, *exact_posterior(evidence, STATES, ACTIONS, scenario.config))


@functools.partial(jax.jit, static_argnames="config")
def apply_move(keys, states, data, config):
    def one(key, state):
        state, (proposed, accepted) = split_merge(key, state, data, config)
        return state.features, state.modes, state.reward_weights, proposed, accepted

    return jax.vmap(one)(keys, states)


@pytest.fixture(scope="module", params=list(SCENARIOS))
def moved(request):
    name = request.param
    scenario = SCENARIOS[name]
    config = scenario.config
    data, evidence, features, modes, probabilities = problem(name)
    rng = np.random.default_rng(20261221)
    start = stationary_states(
        rng, scenario, data, evidence, features, modes, probabilities, NUM_CHAINS, STATES, ACTIONS
    )
    keys = jax.random.split(jax.random.key(7), NUM_CHAINS)
    out = [np.asarray(x) for x in apply_move(keys, start, data, config)]
    return name, out


def test_split_merge_leaves_the_exact_posterior_invariant(moved):
    name, (out_features, out_modes, out_weights, proposed, accepted) = moved
    _, evidence, features, modes, probabilities = problem(name)
    n = STATES.shape[0]
    # Both directions are proposed and accepted often enough for the test to see them.
    assert proposed.sum(axis=0).min() > NUM_CHAINS, proposed.sum(axis=0)
    assert accepted.sum(axis=0).min() > NUM_CHAINS, accepted.sum(axis=0)
    p_values = {
        "F": chi_square_p_value(
            encode(out_features.astype(int), 2),
            np.bincount(
                encode(features.astype(int), 2), probabilities, minlength=2 ** (n * MAX_SKILLS)
            ),
        ),
        "K+": chi_square_p_value(
            out_features.any(axis=1).sum(axis=1),
            np.bincount(features.any(axis=1).sum(axis=1), probabilities, minlength=MAX_SKILLS + 1),
        ),
    }
    for i in range(n):
        p_values[f"f_{i}"] = chi_square_p_value(
            encode(out_features[:, i].astype(int), 2),
            np.bincount(
                encode(features[:, i].astype(int), 2), probabilities, minlength=2**MAX_SKILLS
            ),
        )
        p_values[f"z_{i}"] = chi_square_p_value(
            encode(out_modes[:, i], MAX_SKILLS),
            np.bincount(
                encode(modes[:, i], MAX_SKILLS),
                probabilities,
                minlength=MAX_SKILLS ** ACTIONS.shape[1],
            ),
        )
    if SCENARIOS[name].data_driven:
        pit = reward_pit_values(evidence, out_features, out_modes, out_weights, STATES, ACTIONS)
        p_values["w"] = stats.kstest(pit, "uniform").pvalue
    print(name, proposed.sum(axis=0), accepted.sum(axis=0), p_values)
    assert min(p_values.values()) > P_THRESHOLD, p_values


# ------------------------------------------------------------------------------------------
# The ratio against the model's log joint and a brute-force proposal density.


def brute_force_log_ratio(merged_state, split_state, data, config, a, b, anchors):
    """log π(split) − log π(merged) − log q(merged → split): the full log joint
    (`npbrs.bphmm.likelihood.log_joint`: modes scored directly, no forward algorithm) and
    the split's proposal probability by enumerating every allocation and relabelling."""
    merged_f, merged_z = np.asarray(merged_state.features), np.asarray(merged_state.modes)
    split_f, split_z = np.asarray(split_state.features), np.asarray(split_state.modes)

    def row_joint(i, row, z):
        return float(
            _row_joint(
                jnp.asarray(row),
                jnp.asarray(z),
                merged_state.transition_weights[i],
                data.states[i],
                data.actions[i],
                data.lengths[i],
                merged_state.log_policies,
                data,
            )
        )

    log_q = -np.log(MAX_SKILLS - merged_f.any(axis=0).sum())  # the free slot b
    for i in np.flatnonzero(merged_f[:, a]):
        steps = np.flatnonzero(merged_z[i] == a)
        totals = []  # log L_i(c) for each allocation c
        for keeps_a, keeps_b in ((True, False), (False, True), (True, True)):
            row = merged_f[i].copy()
            row[a], row[b] = keeps_a, keeps_b
            joints = []
            for labels in itertools.product(*[[s for s in (a, b) if row[s]]] * len(steps)):
                z = merged_z[i].copy()
                z[steps] = labels
                if all(
                    z[t] == slot for (r, t), slot in zip(anchors, (a, b), strict=True) if r == i
                ):
                    joints.append(row_joint(i, row, z))
            totals.append(logsumexp(joints) if joints else -np.inf)
        # the allocation is drawn with probability L_i(c) / sum_c L_i(c), the modes given it
        # with probability joint / L_i(c)
        log_q += row_joint(i, split_f[i], split_z[i]) - logsumexp(totals)
    return (
        float(_log_joint(split_state, data, config))
        - float(_log_joint(merged_state, data, config))
        - log_q
    )


_log_joint = jax.jit(log_joint, static_argnames="config")


@jax.jit
def _row_joint(row, z, eta, states, actions, length, table, data):
    """log p(z | f, eta) + log p(a | z, w) of one trajectory, scored step by step."""
    one = data._replace(states=states[None], actions=actions[None], lengths=length[None])
    return (
        modes_log_prob(z[None], row[None], eta[None], one.lengths)[0]
        + emissions_log_likelihood(table, one, z[None])[0]
    )


def random_split(rng, features, modes, a, b, anchors):
    """A split state the move could propose: each row holding a keeps a, b or both, its
    a-steps relabelled among what it keeps, the anchors on a and b."""
    features, modes = features.copy(), modes.copy()
    for i in np.flatnonzero(features[:, a]):
        pinned = {slot for (r, _), slot in zip(anchors, (a, b), strict=True) if r == i}
        options = [
            c
            for c in ((True, False), (False, True), (True, True))
            if all(c[(a, b).index(slot)] for slot in pinned)
        ]
        keeps = options[rng.integers(len(options))]
        features[i, a], features[i, b] = keeps
        kept = [s for s, k in zip((a, b), keeps, strict=True) if k]
        for t in np.flatnonzero(modes[i] == a):
            modes[i, t] = kept[rng.integers(len(kept))]
        for (r, t), slot in zip(anchors, (a, b), strict=True):
            if r == i:
                modes[i, t] = slot
    return features, modes


def test_split_merge_log_ratio_is_the_model_and_proposal_difference():
    """`split_merge_log_ratio` equals log π(split) − log π(merged) − log q(merged → split)
    with π the model's full log joint and q enumerated, on 40 random merged states of the
    three-row problem (c = 2.5, γ = 0.6) and random splits of them: an identity, no false
    alarms."""
    config = SCENARIOS["prior slots"].config
    data, _, features, modes, probabilities = problem("prior slots")
    rng = np.random.default_rng(3)
    ratio = jax.jit(split_merge_log_ratio, static_argnames="config")
    checked = 0
    while checked < 40:
        m = rng.choice(len(probabilities), p=probabilities)
        f, z = features[m], modes[m]
        free = np.flatnonzero(~f.any(axis=0))
        if free.size == 0:
            continue
        positions = rng.choice(z.size, size=2, replace=False)
        anchors = [divmod(int(p), z.shape[1]) for p in positions]
        a = z[anchors[0]]
        if z[anchors[1]] != a:
            continue
        b = int(rng.choice(free))
        eta = rng.gamma(ALPHA + KAPPA * np.eye(MAX_SKILLS), size=(3, MAX_SKILLS, MAX_SKILLS))
        merged = jax.tree.map(
            lambda x: x[0],
            batched_state(f[None], z[None], eta[None], REWARD_WEIGHTS[None], data, config),
        )
        split_f, split_z = random_split(rng, f, z, a, b, anchors)
        split = merged._replace(features=jnp.asarray(split_f), modes=jnp.asarray(split_z))
        rows, steps = np.array(anchors).T
        value = ratio(
            merged,
            data,
            config,
            jnp.int32(a),
            jnp.int32(b),
            merged.log_policies,
            merged.reward_weights[b],
            jnp.asarray(rows),
            jnp.asarray(steps),
            split.features,
        )
        expected = brute_force_log_ratio(merged, split, data, config, a, b, anchors)
        assert float(value) == pytest.approx(expected, abs=2e-4), (f, z, anchors, b)
        checked += 1
