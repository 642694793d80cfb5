"""``npbrs demonstrate``: policies rolled out in a Gymnasium env's own task (issue 17, item 3).

The checks are exact where the model allows it: in Taxi (deterministic) every optimal
episode is a shortest path from its start, so its length and its discounted return are
known per episode from the env's model.
"""

import dataclasses
import json
import re

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

from npbrs.cli import main
from npbrs.demos import Demonstrations, load_demonstrations, save_demonstrations
from npbrs.envs.expert import optimal_actions, roll_out
from npbrs.envs.registry import make_domain
from npbrs.envs.toy_text import DEFAULT_MAX_STEPS, gymnasium_model
from npbrs.errors import InputError
from npbrs.rl.planning import optimal_steps, steps_to_goal, value_iteration
from npbrs.rl.trajectories import trajectories_from_lists

TAXI = "gymnasium:Taxi-v4"
FROZEN = "gymnasium:FrozenLake-v1"


def demonstrate(path, *extra, env=TAXI, policy="optimal", episodes=20, seed=0):
    code = main(
        [
            "demonstrate",
            "--env",
            env,
            "--policy",
            policy,
            "--episodes",
            str(episodes),
            "--seed",
            str(seed),
            "--out",
            str(path),
            *extra,
        ]
    )
    assert code == 0
    return path


def test_taxi_optimal_episodes_are_shortest_paths_with_the_env_reward():
    model = gymnasium_model(TAXI)
    discount, episodes = 0.99, 50
    rollouts = roll_out(model, 0.0, episodes, seed=3, discount=discount)
    assert rollouts.terminated.all()  # every passenger delivered, none cut by the TimeLimit
    shortest = steps_to_goal(model.mdp)
    values = np.asarray(value_iteration(model.mdp, discount).values)
    starts = np.array([s[0] for s in rollouts.states])
    np.testing.assert_array_equal(rollouts.lengths, shortest[starts])
    discounted = [np.sum(r * discount ** np.arange(len(r))) for r in rollouts.rewards]
    np.testing.assert_allclose(discounted, values[starts], rtol=1e-5, atol=1e-4)
    # the starts follow the env's start distribution: the mean length is the model's optimum
    start = np.asarray(model.mdp.start_probs, np.float64)
    used = start > 0
    spread = np.sqrt(np.sum(start[used] * (shortest[used] - optimal_steps(model.mdp)) ** 2))
    assert abs(rollouts.lengths.mean() - optimal_steps(model.mdp)) <= (
        4 * spread / np.sqrt(episodes)
    )
    assert len(set(starts.tolist())) > 25  # a start of its own per episode (300 of them)


def test_ties_among_optimal_actions_are_broken_at_random():
    model = gymnasium_model(TAXI)
    best = optimal_actions(model, 0.99)
    rollouts = roll_out(model, 0.0, 60, seed=1)
    chosen = {}
    for states, actions in zip(rollouts.states, rollouts.actions, strict=True):
        for s, a in zip(states[:-1], actions, strict=True):
            assert a in best[s]  # only optimal actions
            chosen.setdefault(int(s), set()).add(int(a))
    tied = [s for s in chosen if len(best[s]) > 1]
    assert tied, "no visited Taxi state has tied optimal actions"
    assert any(len(chosen[s]) > 1 for s in tied)  # not always the first of them


def test_epsilon_greedy_zero_is_the_optimal_policy_step_for_step(tmp_path):
    optimal = demonstrate(tmp_path / "a.json", episodes=5, seed=7)
    greedy = demonstrate(tmp_path / "b.json", policy="epsilon-greedy:0", episodes=5, seed=7)
    assert greedy.read_bytes() == optimal.read_bytes()


def test_same_seed_same_file_other_seed_other_file(tmp_path, capsys):
    first = demonstrate(tmp_path / "a.json", seed=5).read_bytes()
    assert demonstrate(tmp_path / "b.json", seed=5).read_bytes() == first
    assert demonstrate(tmp_path / "c.json", seed=6).read_bytes() != first
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 3 and out[0].startswith(
        f"wrote 20 episodes of {TAXI} (optimal; 20 terminated, 0 truncated at 200 steps)"
    )
    assert "mean length" in out[0] and "mean return" in out[0]
    doc = json.loads(first)
    assert doc["env"] == TAXI and doc["env_params"] == {}
    assert "observations" not in doc["trajectories"][0]
    npz = demonstrate(tmp_path / "a.npz", seed=5).read_bytes()
    assert demonstrate(tmp_path / "b.npz", seed=5).read_bytes() == npz


def test_the_printed_return_is_the_env_reward(tmp_path, capsys):
    path = demonstrate(tmp_path / "d.json", episodes=10, seed=2)
    model = gymnasium_model(TAXI)
    demos = load_demonstrations(path, model.domain)
    rewards = np.asarray(model.mdp.rewards)[..., 0]  # Taxi is deterministic: one branch
    states, actions = np.asarray(demos.trajectories.states), np.asarray(demos.trajectories.actions)
    mask = np.asarray(demos.trajectories.mask)
    total = np.where(mask, rewards[states[:, :-1], actions], 0).sum() / len(states)
    assert f"mean return {total:.4g} " in capsys.readouterr().out


def test_slippery_frozen_lake_epsilon_greedy_loads_back(tmp_path, capsys):
    params = {"is_slippery": True}
    path = demonstrate(
        tmp_path / "f.npz",
        "--env-kwargs",
        json.dumps(params),
        env=FROZEN,
        policy="epsilon-greedy:0.2",
        episodes=30,
        seed=4,
    )
    demos = load_demonstrations(path, make_domain(FROZEN, **params))
    assert demos.env == FROZEN and demos.env_params == params
    assert demos.trajectories.num_trajectories == 30
    assert "30 episodes of gymnasium:FrozenLake-v1 (epsilon-greedy:0.2;" in (
        capsys.readouterr().out
    )
    # EPS = 0.2 shows: about 0.2 x 3/4 of the steps take a non-optimal action
    best = optimal_actions(gymnasium_model(FROZEN, **params), 0.99)
    steps = [
        (s, a)
        for row in demos.trajectories.to_lists()
        for s, a in zip(row["states"][:-1], row["actions"], strict=True)
    ]
    off = np.mean([a not in best[s] for s, a in steps])
    assert 0.03 < off < 0.35, off


def test_an_env_without_a_time_limit_is_cut_at_the_model_cap():
    model = gymnasium_model("gymnasium:CliffWalking-v1")  # no max_episode_steps
    assert model.mdp.max_steps == DEFAULT_MAX_STEPS
    rollouts = roll_out(model, 1.0, 3, seed=0)  # a random walk: far from the goal in 1000
    assert not rollouts.terminated.any()
    np.testing.assert_array_equal(rollouts.lengths, [DEFAULT_MAX_STEPS] * 3)


class ChainEnv(gymnasium.Env):
    """Three states in a row, "right" or "stay"; the last one ends the episode. An env with
    a model and no decoder npbrs knows."""

    def __init__(self):
        self.observation_space, self.action_space = spaces.Discrete(3), spaces.Discrete(2)
        self.P = {
            s: {0: [(1.0, min(s + 1, 2), -1.0, s + 1 >= 2)], 1: [(1.0, s, -1.0, False)]}
            for s in range(3)
        }
        self.P[2] = {0: [(1.0, 2, 0.0, False)], 1: [(1.0, 2, 0.0, False)]}
        self.initial_state_distrib = np.array([1.0, 0.0, 0.0])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = 0
        return 0, {}

    def step(self, action):
        _, self.s, reward, terminated = self.P[self.s][int(action)][0]
        return self.s, reward, terminated, False, {}


CHAIN = "gymnasium:npbrs-tests/Chain-v0"
if "npbrs-tests/Chain-v0" not in gymnasium.registry:
    gymnasium.register("npbrs-tests/Chain-v0", entry_point=ChainEnv, max_episode_steps=20)


def test_observations_of_an_env_without_a_decoder_are_not_written(tmp_path):
    name = CHAIN
    rollouts = roll_out(gymnasium_model(name), 0.0, 2, seed=0)
    demos = Demonstrations(name, {}, trajectories_from_lists(rollouts.states, rollouts.actions))
    with pytest.raises(InputError, match="no decoder"):
        save_demonstrations(tmp_path / "g.json", demos, observations=True)
    assert not (tmp_path / "g.json").exists()
    save_demonstrations(tmp_path / "g.json", demos)  # without observations: fine
    assert load_demonstrations(tmp_path / "g.json", make_domain(name)).env == name


@pytest.mark.parametrize(
    "epsilon, episodes, seed, message",
    [
        (1.5, 3, 0, "epsilon must be a number in [0, 1], got 1.5"),
        (float("nan"), 3, 0, "epsilon must be a number in [0, 1], got nan"),
        (True, 3, 0, "epsilon must be a number"),
        (0.0, 0, 0, "episodes must be an integer in [1, 10000], got 0"),
        (0.0, 3, -1, "seed must be an integer in [0, 4294967295], got -1"),
    ],
)
def test_the_python_api_refuses_what_the_command_line_refuses(epsilon, episodes, seed, message):
    with pytest.raises(InputError, match=re.escape(message)):
        roll_out(gymnasium_model(TAXI), epsilon, episodes, seed)


def test_a_step_outside_the_model_is_refused():
    model = gymnasium_model(FROZEN, is_slippery=False)
    wrong = dataclasses.replace(
        model.domain, next_states=np.roll(model.domain.next_states, 1, axis=0)
    )
    with pytest.raises(InputError, match="which its P does not list"):
        roll_out(dataclasses.replace(model, domain=wrong), 0.0, 3, seed=0)


@pytest.mark.parametrize("name", ["o.json", "o.npz"])
def test_observations_round_trip(tmp_path, name):
    path = demonstrate(tmp_path / name, "--observations", episodes=8, seed=9)
    domain = make_domain(TAXI)
    demos = load_demonstrations(path, domain)
    rows = demos.trajectories.to_lists()
    if name.endswith(".json"):
        items = json.loads(path.read_text())["trajectories"]
        observed = [item["observations"] for item in items]
    else:
        with np.load(path) as arrays:
            observations = arrays["observations"]
        assert observations.shape[-1] == len(domain.state_fields) == 4
        observed = [observations[i, : len(r["states"])].tolist() for i, r in enumerate(rows)]
    for row, tuples in zip(rows, observed, strict=True):
        assert [tuple(o) for o in tuples] == [domain.decode(s) for s in row["states"]]
    # passenger (index 2) and destination (3): the state variables a ground truth is made of
    assert {o[3] for tuples in observed for o in tuples} <= set(range(4))


def test_an_inconsistent_observation_is_refused(tmp_path):
    domain = make_domain(TAXI)
    path = demonstrate(tmp_path / "o.json", "--observations", episodes=3, seed=9)
    doc = json.loads(path.read_text())
    observation = doc["trajectories"][1]["observations"][2]
    observation[3] = (observation[3] + 1) % 4  # another destination: another state
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError) as info:
        load_demonstrations(path, domain)
    message = str(info.value)
    assert str(path) in message and "trajectory 1: observations[2] = " in message
    assert "does not match states[2]" in message
    with pytest.raises(InputError, match="observation tuples need the env"):
        load_demonstrations(path)

    npz = demonstrate(tmp_path / "o.npz", "--observations", episodes=3, seed=9)
    with np.load(npz) as arrays:
        arrays = dict(arrays)
    arrays["observations"][2, 4, 0] += 1  # another row
    with open(npz, "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(InputError, match=r"trajectory 2: observations\[4\] = .* does not match"):
        load_demonstrations(npz, domain)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env", "gymnasium:NoSuchEnv-v0"], "gymnasium:NoSuchEnv-v0"),
        (["--env", "gymnasium:CartPole-v1"], "publishes no tabular model"),
        (["--env", "nowhere"], "argument --env: 'nowhere'; valid: grid-world"),
        (["--env", FROZEN, "--env-kwargs", "{is_slippery: 1"], "must be a JSON object"),
        (["--env", FROZEN, "--env-kwargs", "[1]"], "must be a JSON object"),
        (["--env", FROZEN, "--env-kwargs", '{"map_name": "9x9"}'], "rejects the keyword arguments"),
        (["--env", FROZEN, "--env-kwargs", '{"slippery": true}'], "rejects the keyword arguments"),
        (["--env", "four-rooms"], "four-rooms has no task of its own to demonstrate"),
        (["--env", CHAIN, "--observations"], "--observations: npbrs knows no decoder"),
        (
            ["--env", TAXI, "--env-kwargs", '{"max_episode_steps": 20000}'],
            "demonstrate records at most 10000",
        ),
        (
            ["--policy", "greedy"],
            "must be optimal or epsilon-greedy:EPS (EPS in [0, 1]), got 'greedy'",
        ),
        (["--policy", "epsilon-greedy:1.5"], "must be optimal or epsilon-greedy:EPS"),
        (["--policy", "epsilon-greedy:nan"], "must be optimal or epsilon-greedy:EPS"),
        (["--policy", "epsilon-greedy"], "must be optimal or epsilon-greedy:EPS"),
        (["--policy", "optimal:0.1"], "must be optimal or epsilon-greedy:EPS"),
        (["--episodes", "0"], "argument --episodes: must be an integer in [1, 10000], got 0"),
        (["--episodes", "10001"], "argument --episodes: must be an integer in [1, 10000]"),
        (["--seed", "-1"], "argument --seed: must be an integer in [0, 4294967295]"),
        (["--discount", "1"], "argument --discount: must be a finite number in (0, 1), got '1'"),
        (["--discount", "0"], "argument --discount: must be a finite number in (0, 1)"),
        (["--out", "OUT.txt"], "--out must end in .json or .npz"),
    ],
)
def test_bad_input_prints_one_line_exits_2_and_writes_nothing(argv, message, tmp_path, capsys):
    argv = [str(tmp_path / a) if a.startswith("OUT") else a for a in argv]
    defaults = {
        "--env": TAXI,
        "--policy": "optimal",
        "--episodes": "3",
        "--out": str(tmp_path / "OUT.json"),
    }
    for option, value in defaults.items():
        if option not in argv:
            argv += [option, value]
    code = main(["demonstrate", *argv])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and message in err and "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []  # no file, not even a temporary one
