"""`npbrs.envs.toy_text`: Gymnasium's tabular models as npbrs domains, checked against the
envs themselves (their own P branch by branch, their own step() under the optimal policy)."""

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from scipy import stats

from npbrs.envs import make_domain
from npbrs.envs.features import reward_features
from npbrs.envs.toy_text import DEFAULT_MAX_STEPS, from_gymnasium, gymnasium_model
from npbrs.errors import InputError
from npbrs.rl import value_iteration

VARIANTS = [
    ("FrozenLake-v1", {}),
    ("FrozenLake-v1", {"is_slippery": False}),
    ("FrozenLake-v1", {"map_name": "8x8"}),
    ("CliffWalking-v1", {}),
    ("CliffWalking-v1", {"is_slippery": True}),
    ("Taxi-v4", {}),
    ("Taxi-v4", {"is_rainy": True}),
]


def make(env_id, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gymnasium.make(env_id, **kwargs)


@pytest.mark.parametrize("env_id, kwargs", VARIANTS)
def test_the_model_is_the_envs_own_p_branch_by_branch(env_id, kwargs):
    env = make(env_id, **kwargs).unwrapped
    model = gymnasium_model(f"gymnasium:{env_id}", **kwargs)
    domain, mdp = model.domain, model.mdp
    next_states, probs = np.asarray(mdp.next_states), np.asarray(mdp.next_probs)
    rewards, terminal = np.asarray(mdp.rewards), np.asarray(mdp.terminal)
    assert np.array_equal(next_states, domain.next_states)
    assert np.array_equal(probs, domain.next_probs)
    for s in range(env.observation_space.n):
        for a in range(env.action_space.n):
            ours = [
                (p, int(n), r)
                for p, n, r in zip(probs[s, a], next_states[s, a], rewards[s, a], strict=True)
                if p > 0
            ]
            theirs = [(np.float32(p), int(n), np.float32(r)) for p, n, r, _ in env.P[s][a] if p > 0]
            assert ours == theirs, (s, a)
            if not terminal[s]:  # a terminating branch enters a terminal state, and back
                for _, n, _, done in env.P[s][a]:
                    assert terminal[n] == done or not _reachable(model)[s], (s, a, n)
    assert np.allclose(np.asarray(mdp.start_probs), env.initial_state_distrib)
    assert mdp.max_steps == (make(env_id, **kwargs).spec.max_episode_steps or DEFAULT_MAX_STEPS)
    assert domain.name == f"gymnasium:{env_id}" and domain.params == kwargs


def _reachable(model) -> np.ndarray:
    """States an episode can visit (breadth first over the real branches)."""
    mdp = model.mdp
    nxt, probs, terminal = (
        np.asarray(mdp.next_states),
        np.asarray(mdp.next_probs),
        np.asarray(mdp.terminal),
    )
    reached = np.asarray(mdp.start_probs) > 0
    while True:
        live = reached & ~terminal
        grown = reached.copy()
        grown[nxt[live][probs[live] > 0]] = True
        if (grown == reached).all():
            return reached
        reached = grown


def test_decoded_state_tables_are_the_envs_variables():
    taxi = make("Taxi-v4").unwrapped
    domain = make_domain("gymnasium:Taxi-v4")
    assert domain.state_fields == ("row", "col", "passenger", "destination")
    assert [list(taxi.decode(s)) for s in range(500)] == domain.state_table.tolist()
    assert domain.action_names == ("south", "north", "east", "west", "pickup", "dropoff")
    # Taxi's terminal states: the passenger dropped at the destination, the taxi there.
    terminal = np.flatnonzero(np.asarray(gymnasium_model("gymnasium:Taxi-v4").mdp.terminal))
    assert sorted(tuple(domain.state_table[s]) for s in terminal) == sorted(
        (*taxi.locs[d], d, d) for d in range(4)
    )
    lake = make_domain("gymnasium:FrozenLake-v1", map_name="8x8")
    assert lake.state_table.tolist() == [[s // 8, s % 8] for s in range(64)]
    cliff = make_domain("gymnasium:CliffWalking-v1")
    assert cliff.state_table.tolist() == [[s // 12, s % 12] for s in range(48)]
    assert all(d.decoded for d in (domain, lake, cliff))
    assert reward_features(domain, "variables").shape == (500, 5 + 5 + 5 + 4)
    with pytest.raises(
        InputError, match="'passenger' is not a 0/1 flag; use the reward features 'variables'"
    ):
        reward_features(domain, "cells+flags")


def test_known_optimal_values():
    lake = gymnasium_model("gymnasium:FrozenLake-v1", is_slippery=False)
    start = int(np.argmax(np.asarray(lake.mdp.start_probs)))
    # six moves to the goal, reward 1 on the last
    assert float(value_iteration(lake.mdp, 0.99).values[start]) == pytest.approx(0.99**5)
    cliff = gymnasium_model("gymnasium:CliffWalking-v1")
    start = int(np.argmax(np.asarray(cliff.mdp.start_probs)))
    # 13 steps of -1 along the cliff's edge (discount 1 - 1e-9: undiscounted up to 1e-7)
    assert float(value_iteration(cliff.mdp, 1 - 1e-9).values[start]) == pytest.approx(-13, abs=1e-5)


def _greedy_return(env, policy, state, steps):
    env.reset(seed=0)
    env.unwrapped.s = int(state)
    total = 0.0
    for _ in range(steps):
        _, reward, terminated, truncated, _ = env.step(int(policy[env.unwrapped.s]))
        total += reward
        if terminated or truncated:
            return total, terminated
    return total, False


def test_taxi_optimal_policy_on_the_model_earns_its_value_in_the_real_env():
    """From each of Taxi's 300 start states, the greedy policy of the model's values earns
    in the real env exactly the model's undiscounted return of that policy."""
    model = gymnasium_model("gymnasium:Taxi-v4")
    plan = value_iteration(model.mdp, 1 - 1e-9)
    policy = np.asarray(plan.policy)
    nxt, rewards = np.asarray(model.mdp.next_states), np.asarray(model.mdp.rewards)
    terminal = np.asarray(model.mdp.terminal)
    env = make("Taxi-v4")
    starts = np.flatnonzero(np.asarray(model.mdp.start_probs))
    assert starts.size == 300
    returns = []
    for s0 in starts:
        expected, s = 0.0, int(s0)
        while not terminal[s]:
            expected += float(rewards[s, policy[s], 0])
            s = int(nxt[s, policy[s], 0])
        got, terminated = _greedy_return(env, policy, s0, 200)
        assert terminated and got == expected, s0
        assert got == pytest.approx(float(plan.values[s0]), abs=1e-4)
        returns.append(got)
    # Taxi's optimal mean return over its 300 (uniform) start states: 20 - 12.07 steps
    assert np.mean(returns) == pytest.approx(7.93, abs=0.005)


def test_slippery_frozen_lake_success_rate_matches_the_model():
    """The greedy policy's success probability on the model (an exact linear solve) against
    3000 episodes of the real slippery env: a two-sided binomial test, false alarm 1e-4."""
    model = gymnasium_model("gymnasium:FrozenLake-v1")
    policy = np.asarray(value_iteration(model.mdp, 0.9999).policy)
    nxt, probs = np.asarray(model.mdp.next_states), np.asarray(model.mdp.next_probs)
    terminal, rewards = np.asarray(model.mdp.terminal), np.asarray(model.mdp.rewards)
    num = model.domain.num_states
    transition, reward = np.zeros((num, num)), np.zeros(num)
    for s in np.flatnonzero(~terminal):
        for p, n, r in zip(
            probs[s, policy[s]], nxt[s, policy[s]], rewards[s, policy[s]], strict=True
        ):
            transition[s, n] += p
            reward[s] += p * r
    success = np.linalg.solve(np.eye(num) - transition, reward)  # undiscounted, no time limit
    env = make("FrozenLake-v1", max_episode_steps=10_000)
    wins = 0
    for episode in range(3000):
        state, _ = env.reset(seed=episode)
        while True:
            state, reward, terminated, truncated, _ = env.step(int(policy[state]))
            if terminated or truncated:
                wins += reward > 0
                break
    assert stats.binomtest(wins, 3000, success[0]).pvalue > 1e-4
    assert 0.8 < success[0] < 0.85  # the 4 x 4 lake's known optimum, about 0.82


def test_an_env_instance_and_an_id_give_the_same_model():
    env = make("FrozenLake-v1", is_slippery=False)
    by_instance, by_id = (
        from_gymnasium(env),
        gymnasium_model("gymnasium:FrozenLake-v1", is_slippery=False),
    )
    assert by_instance.env_id == "FrozenLake-v1" and by_instance.kwargs["is_slippery"] is False
    assert np.array_equal(by_instance.domain.next_states, by_id.domain.next_states)
    assert np.array_equal(np.asarray(by_instance.mdp.rewards), np.asarray(by_id.mdp.rewards))


class ModelEnv(gymnasium.Env):
    """A hand-made env publishing ``P`` (to feed from_gymnasium models that are not)."""

    def __init__(self, model, num_states=2, num_actions=1):
        self.P = model
        self.observation_space = spaces.Discrete(num_states)
        self.action_space = spaces.Discrete(num_actions)


def ok_model():
    return {0: {0: [(1.0, 1, 0.0, False)]}, 1: {0: [(0.5, 0, 1.0, False), (0.5, 1, 0.0, False)]}}


def test_a_generic_env_gets_a_layout_not_variables():
    model = from_gymnasium(ModelEnv(ok_model()))
    assert model.env_id == "ModelEnv" and not model.domain.decoded
    assert model.domain.next_states.shape == (2, 1, 2)
    assert np.allclose(np.asarray(model.mdp.start_probs), 0.5)  # none published: uniform
    with pytest.raises(InputError, match="has no known decoder"):
        reward_features(model.domain, "variables")
    assert reward_features(model.domain, "states").shape == (2, 2)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda m: m[1][0].pop(), r"the probabilities of P\[1\]\[0\] sum to 0.5, not 1"),
        (
            lambda m: m[0][0].__setitem__(0, (1.0, 2, 0.0, False)),
            r"goes to state 2, not in \[0, 2\)",
        ),
        (lambda m: m[0][0].__setitem__(0, (1.0, -1, 0.0, False)), "goes to state -1"),
        (lambda m: m[0][0].__setitem__(0, (1.5, 1, 0.0, False)), "probability 1.5, not a number"),
        (lambda m: m[0][0].__setitem__(0, (1.0, 1, float("nan"), False)), "reward nan"),
        (lambda m: m[0][0].__setitem__(0, (1.0, 1)), r"P\[0\]\[0\]\[0\] = \(1.0, 1\) is not"),
        (lambda m: m[0].__setitem__(0, []), r"P\[0\]\[0\] has no branch"),
        (lambda m: m.pop(1), "one entry for every state 0..1"),
        (lambda m: m[1].__setitem__(1, [(1.0, 0, 0.0, False)]), "one entry for every action 0..0"),
    ],
)
def test_a_p_that_is_not_a_model_is_refused(change, message):
    model = ok_model()
    change(model)
    with pytest.raises(InputError, match=message):
        from_gymnasium(ModelEnv(model))


@pytest.mark.parametrize(
    "name, kwargs, message",
    [
        ("gymnasium:Nope-v0", {}, "gymnasium:Nope-v0: Environment `Nope` doesn't exist"),
        ("gymnasium:Taxi-v3", {}, "deprecated. Please use `Taxi-v4`"),
        ("gymnasium:Taxi-v4", {"foo": 1}, "rejects the keyword arguments {'foo': 1}: .*'foo'"),
        ("gymnasium:FrozenLake-v1", {"map_name": "9x9"}, "unknown key '9x9'"),
        ("gymnasium:Blackjack-v1", {}, r"publishes no tabular model: it needs env.unwrapped.P"),
        ("gymnasium:CartPole-v1", {}, "publishes no tabular model"),
        ("gymnasium:Taxi-v4", {"fickle_passenger": True}, "outside P"),
        ("gymnasium:Taxi-v4", {"render_mode": "human"}, "rendering is not part of the model"),
        ("gymnasium:Taxi-v4", {"x": float("nan")}, "must be JSON values"),
        (
            "gymnasium:",
            {},
            "unknown env 'gymnasium:'; valid: grid-world, four-rooms, "
            "code-game-world, or gymnasium:ID",
        ),
    ],
)
def test_bad_gymnasium_names_and_kwargs_are_named(name, kwargs, message):
    with pytest.raises(InputError, match=message):
        make_domain(name, **kwargs)


def test_termination_that_is_not_a_property_of_the_state_is_refused():
    # State 2 is entered terminating from 0 and not from 1, and both are starts.
    model = {
        0: {0: [(1.0, 2, 1.0, True)]},
        1: {0: [(1.0, 2, 0.0, False)]},
        2: {0: [(1.0, 2, 0.0, False)]},
    }
    with pytest.raises(
        InputError, match="state 2 is entered both with terminated=True and without"
    ):
        from_gymnasium(ModelEnv(model, num_states=3))
    # Entered without termination only from a terminal state (absorbing): a model.
    model[1][0] = [(1.0, 1, 0.0, False)]
    assert np.asarray(from_gymnasium(ModelEnv(model, num_states=3)).mdp.terminal).tolist() == [
        False,
        False,
        True,
    ]


def test_npbrs_own_gymnasium_envs_come_back_as_their_domain():
    from npbrs.envs import make_four_rooms

    model = gymnasium_model("gymnasium:npbrs.envs.gym:npbrs/FourRooms-v0", goal=[7, 9])
    rooms = make_four_rooms()
    assert model.domain.decoded and model.domain.state_fields == rooms.state_fields
    assert np.array_equal(model.domain.state_table, rooms.state_table)
    assert model.domain.grid == rooms.grid
    goal = rooms.encode((7, 9))
    assert np.flatnonzero(np.asarray(model.mdp.terminal)).tolist() == [goal]


def test_policy_arrows_follow_the_envs_own_action_names():
    """FrozenLake's action 0 is "left", Taxi's 0 "south": an arrow must point that way."""
    import matplotlib

    matplotlib.use("Agg")
    from npbrs.plotting import action_moves, draw_policy, plt

    lake, taxi = make_domain("gymnasium:FrozenLake-v1"), make_domain("gymnasium:Taxi-v4")
    assert action_moves(lake).tolist() == [[0, -1], [1, 0], [0, 1], [-1, 0]]
    assert action_moves(taxi).tolist() == [[1, 0], [-1, 0], [0, 1], [0, -1], [0, 0], [0, 0]]
    figure, ax = plt.subplots()
    draw_policy(ax, [[1, 1], [2, 2], [3, 3]], [0, 4, 1], moves=action_moves(taxi))
    (arrows,) = ax.collections
    # south, then north (pickup draws nothing); y is d_row (row 0 at the top), x is d_col
    assert np.allclose(arrows.U, [0, 0]) and np.sign(arrows.V).tolist() == [1, -1]
    plt.close(figure)


def test_option_figures_draw_a_state_the_option_acts_in_per_cell():
    """Taxi has 20 states per cell; the arrow of a cell comes from one the option acts in."""
    from npbrs.skills.figures import base_states

    taxi = make_domain("gymnasium:Taxi-v4")
    table = taxi.state_table
    assert (table[base_states(taxi)][:, 2:] == 0).all()  # no restriction: (passenger, dest) 0
    riding_to_b = (table[:, 2] == 4) & (table[:, 3] == 3) & (table[:, 0] < 2)
    chosen = base_states(taxi, riding_to_b)
    cells = [tuple(c) for c in taxi.cells]
    for cell, state in zip(cells, chosen, strict=True):
        if cell[0] < 2:
            assert tuple(table[state]) == (*cell, 4, 3)
        else:
            assert state == -1
