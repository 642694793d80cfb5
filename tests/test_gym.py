"""The Gymnasium environments: API conformance, determinism, agreement with the MDP arrays."""

import subprocess
import sys

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy import stats

from npbrs.envs import CURRICULUM, make_code_game_world, make_four_rooms, make_mdp
from npbrs.envs.gym import ENV_IDS, CodeGameWorldEnv, FourRoomsEnv, GridWorldEnv, TabularEnv
from npbrs.errors import InputError
from npbrs.rl import value_iteration

# Optimal steps of the curriculum tasks from their start corner (docs/design.md §4).
OPTIMAL_STEPS = {1: 12, 2: 14, 3: 20, 4: 20, 5: 17, 6: 19, 7: 25, 8: 67}

VARIANTS = [
    ("npbrs/GridWorld-v0", {}),
    ("npbrs/GridWorld-v0", {"goal": (5, 5), "slip": 0.3, "max_steps": 50}),
    ("npbrs/FourRooms-v0", {}),
    ("npbrs/FourRooms-v0", {"goal": "right-hallway", "slip": 0.2}),
    ("npbrs/CodeGameWorld-v0", {}),
    ("npbrs/CodeGameWorld-v0", {"task": 5, "password": "C-A-B", "slip": 0.1}),
]


def registered_ids():
    return sorted(env_id for env_id in gymnasium.registry if env_id.startswith("npbrs/"))


def test_registered_ids_are_the_documented_ones():
    assert registered_ids() == sorted(ENV_IDS)


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_check_env_every_registered_id(env_id):
    env = gymnasium.make(env_id)
    # The unwrapped env (which `make` gives a spec, so the render modes are checked too);
    # checking the wrapped one only adds a warning that it is wrapped.
    check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize(("env_id", "kwargs"), VARIANTS[1::2])
def test_check_env_with_arguments(env_id, kwargs):
    check_env(gymnasium.make(env_id, **kwargs).unwrapped)


@pytest.mark.parametrize(("env_id", "kwargs"), VARIANTS)
def test_same_seed_same_rollout(env_id, kwargs):
    def rollout(env_seed, action_seed, num_steps=400):
        env = gymnasium.make(env_id, **kwargs)
        actions = np.random.default_rng(action_seed).integers(env.action_space.n, size=num_steps)
        obs, _ = env.reset(seed=env_seed)
        record = [("reset", obs)]
        for action in actions:
            obs, reward, terminated, truncated, info = env.step(int(action))
            record.append((obs, reward, terminated, truncated, info["observation"]))
            if terminated or truncated:
                obs, _ = env.reset()  # no seed: continues the seeded generator
                record.append(("reset", obs))
        return record

    first = rollout(env_seed=7, action_seed=11)
    assert first == rollout(env_seed=7, action_seed=11)
    if kwargs.get("slip", 0.0) > 0:
        # The seed matters: with slipping the same actions give another rollout.
        assert first != rollout(env_seed=8, action_seed=11)


def arrays_model(mdp, s, a):
    """P[s][a] built directly from the MDP arrays."""
    next_states = np.asarray(mdp.next_states)[s, a]
    probs = np.asarray(mdp.next_probs)[s, a]
    rewards = np.asarray(mdp.rewards)[s, a]
    terminal = np.asarray(mdp.terminal)
    return [
        (float(p), int(ns), float(r), bool(terminal[ns]))
        for p, ns, r in zip(probs, next_states, rewards, strict=True)
        if p > 0
    ]


@pytest.mark.parametrize(("env_id", "kwargs"), VARIANTS)
def test_env_agrees_with_the_mdp_arrays(env_id, kwargs):
    env = gymnasium.make(env_id, **kwargs).unwrapped
    mdp = env.mdp
    # The env's MDP is the one make_mdp builds for its (domain, task).
    reference = make_mdp(env.domain, env.task, env.max_steps)
    for name in ("next_states", "next_probs", "rewards", "terminal", "start_probs"):
        np.testing.assert_array_equal(
            np.asarray(getattr(mdp, name)), np.asarray(getattr(reference, name))
        )
    assert mdp.max_steps == reference.max_steps == env.max_steps

    terminal = np.asarray(mdp.terminal)
    rng = np.random.default_rng(3)
    non_terminal = np.flatnonzero(~terminal)
    env.reset(seed=5)
    for s in rng.choice(non_terminal, size=300):
        a = int(rng.integers(env.action_space.n))
        model = arrays_model(mdp, int(s), a)
        assert env.P[int(s)][a] == model
        assert np.isclose(sum(p for p, *_ in model), 1.0, atol=1e-6)
        obs, info = env.reset(options={"state": int(s)})
        assert obs == s and info["observation"] == env.decode(s)
        obs, reward, terminated, truncated, info = env.step(a)
        assert (info["prob"], obs, reward, terminated) in model
        assert info["observation"] == env.decode(obs)
        assert not truncated
        if env.domain.is_deterministic:
            assert model == [(1.0, obs, reward, terminated)]


def test_slippery_branch_frequencies_match_next_probs():
    # Chi-square goodness of fit of the sampled successors against P(s' | s, a), from a cell
    # where the four slip directions lead to four different cells. A correct sampler fails
    # with probability 1e-6 (the seed is fixed, so the outcome is too).
    env = FourRoomsEnv(slip=0.4)
    s = env.encode(3, 3)
    action = 1
    model = env.P[s][action]
    targets = sorted({ns for _, ns, _, _ in model})
    assert len(targets) == 4
    expected = np.array([sum(p for p, ns, *_ in model if ns == t) for t in targets])
    env.reset(seed=2024)
    counts = dict.fromkeys(targets, 0)
    num_draws = 8000
    for _ in range(num_draws):
        env.reset(options={"state": s})
        obs, *_ = env.step(action)
        counts[obs] += 1
    observed = np.array([counts[t] for t in targets])
    assert stats.chisquare(observed, expected * num_draws).pvalue > 1e-6


@pytest.mark.parametrize("number", sorted(CURRICULUM))
def test_optimal_policy_of_the_arrays_solves_the_gym_task_in_optimal_steps(number):
    # Plan on the TabularMDP, act in the gym env: the step counts of docs/design.md §4 come out.
    env = CodeGameWorldEnv(task=number)
    policy = np.asarray(value_iteration(env.mdp, 0.99).policy)
    start = (1, 1) if number == 4 else (11, 11)
    obs, _ = env.reset(seed=0, options={"state": (*start, 0, 0, 0, 0, 0, 0, 0)})
    total, steps, terminated, truncated = 0.0, 0, False, False
    while not (terminated or truncated or steps >= 200):
        obs, reward, terminated, truncated, _ = env.step(int(policy[obs]))
        total += reward
        steps += 1
    assert terminated and steps == OPTIMAL_STEPS[number]
    assert total == -(steps - 1) + 1.0


def test_code_game_is_solved_through_the_gym_interface():
    env = CodeGameWorldEnv(task=8, password="BCA", render_mode="ansi")
    env.reset(seed=0, options={"state": (1, 1, 0, 0, 0, 0, 0, 0, 0)})
    enter, input_a, input_b, input_c = 4, 5, 6, 7
    for action, expected in [
        (enter, (1, 1, 1, 0, 0, 0, 0, 0, 0)),
        (input_b, (1, 1, 1, 1, 0, 0, 0, 0, 0)),
        (input_c, (1, 1, 1, 1, 1, 0, 0, 0, 0)),
        (input_a, (1, 1, 1, 1, 1, 1, 0, 0, 0)),
    ]:
        _, _, terminated, _, info = env.step(action)
        assert info["observation"] == expected and not terminated
    assert "typed [B C A]" in env.render()
    _, _, _, _, info = env.step(enter)
    assert info["observation"] == (1, 1, 0, 0, 0, 0, 1, 0, 0)
    text = env.render()
    assert "game1:solved" in text and "(enter/exit)" in text


def test_reset_options_state():
    env = FourRoomsEnv(goal=(7, 9))
    s = env.encode(1, 1)
    assert env.encode((1, 1)) == s and env.decode(s) == (1, 1)
    assert env.reset(seed=0, options={"state": s}) == (s, {"observation": (1, 1), "prob": 1.0})
    assert env.reset(options={"state": (1, 1)})[0] == s
    assert env.reset(options={"state": np.int64(s)})[0] == s
    assert env.reset(options={"state": None})[1]["prob"] == pytest.approx(1 / 103)
    for bad, message in [
        (-1, "out of range"),
        (104, "out of range"),
        (env.encode(7, 9), "terminal"),
        ((0, 0), "is not a state"),
        (1.5, "state index or an observation tuple"),
        ("corner", "state index or an observation tuple"),
    ]:
        with pytest.raises(InputError, match=message):
            env.reset(options={"state": bad})
    with pytest.raises(InputError, match="unknown reset option"):
        env.reset(options={"start": s})


def test_every_state_round_trips_through_encode_decode():
    env = CodeGameWorldEnv()
    for s in range(env.observation_space.n):
        assert env.encode(env.decode(s)) == s
        assert env.encode(*env.decode(s)) == s


def test_reset_draws_uniformly_from_the_start_set():
    env = gymnasium.make("npbrs/FourRooms-v0")
    starts = {env.reset(seed=seed)[1]["observation"] for seed in range(2000)}
    assert (11, 11) not in starts
    assert len(starts) == 103  # every non-goal cell, from 2000 draws of 103 (P(miss) < 1e-6)


def test_termination_truncation_and_reset_needed():
    env = FourRoomsEnv(max_steps=3)
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.step(0)
    env.reset(seed=0, options={"state": (11, 10)})
    obs, reward, terminated, truncated, _ = env.step(1)  # right, into the goal
    assert env.decode(obs) == (11, 11) and reward == 1.0 and terminated and not truncated
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.step(0)
    env.reset(options={"state": (1, 1)})
    results = [env.step(0)[1:4] for _ in range(3)]  # up, into the wall: stays put
    assert results == [(-1.0, False, False), (-1.0, False, False), (-1.0, False, True)]
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.step(0)


@pytest.mark.parametrize("action", [-1, 4, 1.0, "up", None])
def test_bad_actions_raise(action):
    env = FourRoomsEnv()
    env.reset(seed=0)
    with pytest.raises(InputError, match="action"):
        env.step(action)


def test_render_modes():
    text_env = CodeGameWorldEnv(task=8, render_mode="ansi")
    text_env.reset(seed=0)
    text = text_env.render()
    lines = text.splitlines()
    assert lines[11][11] == "A"  # the task-8 start is the bottom-right corner
    assert lines[1][1] == "1" and lines[1][11] == "2" and lines[11][1] == "3"
    assert lines[0] == "#" * 13 and "not in a code game" in text

    image_env = FourRoomsEnv(render_mode="rgb_array")
    image_env.reset(seed=0, options={"state": (3, 6)})
    image = image_env.render()
    assert image.dtype == np.uint8 and image.shape == (13 * 16, 13 * 16, 3)
    agent = image[3 * 16 + 8, 6 * 16 + 8]
    goal = image[11 * 16 + 8, 11 * 16 + 8]
    wall = image[0, 0]
    assert len({tuple(agent), tuple(goal), tuple(wall)}) == 3
    assert image_env.render() is not image  # a fresh array per call

    silent = FourRoomsEnv()
    silent.reset(seed=0)
    with pytest.warns(UserWarning, match="without a render_mode"):
        assert silent.render() is None


@pytest.mark.parametrize(
    ("env_id", "kwargs", "message"),
    [
        ("npbrs/FourRooms-v0", {"goal": (0, 0)}, "wall or off the"),
        ("npbrs/FourRooms-v0", {"goal": (6, 6)}, "wall or off the"),
        ("npbrs/GridWorld-v0", {"goal": (20, 3)}, "wall or off the"),
        ("npbrs/FourRooms-v0", {"goal": (1, 2, 3)}, "goal must be a"),
        ("npbrs/FourRooms-v0", {"goal": (1.0, 2.0)}, "goal must be a"),
        ("npbrs/FourRooms-v0", {"goal": "middle"}, "unknown position"),
        ("npbrs/FourRooms-v0", {"slip": 1.5}, "slip must be"),
        ("npbrs/GridWorld-v0", {"slip": "high"}, "slip must be"),
        ("npbrs/FourRooms-v0", {"max_steps": 0}, "max_steps must be"),
        ("npbrs/FourRooms-v0", {"max_steps": 2.5}, "max_steps must be"),
        ("npbrs/FourRooms-v0", {"password": "ABC"}, "unknown argument"),
        ("npbrs/GridWorld-v0", {"start": (1, 1)}, "unknown argument"),
        ("npbrs/CodeGameWorld-v0", {"task": 9}, "unknown task"),
        ("npbrs/CodeGameWorld-v0", {"task": 0}, "unknown task"),
        ("npbrs/CodeGameWorld-v0", {"task": "3"}, "task must be an integer"),
        ("npbrs/CodeGameWorld-v0", {"password": "ABA"}, "permutation of 'ABC'"),
        ("npbrs/CodeGameWorld-v0", {"password": 123}, "password must be a string"),
        ("npbrs/CodeGameWorld-v0", {"max_steps": -5}, "max_steps must be"),
        ("npbrs/CodeGameWorld-v0", {"goal": (1, 1)}, "unknown argument"),
    ],
)
def test_bad_kwargs_raise_input_error(env_id, kwargs, message):
    with pytest.raises(InputError, match=message):
        gymnasium.make(env_id, **kwargs)


def test_bad_constructor_arguments_raise_input_error():
    with pytest.raises(InputError, match="render_mode"):
        FourRoomsEnv(render_mode="human")
    with pytest.raises(InputError, match="Domain"):
        TabularEnv("four-rooms", CURRICULUM[1])
    with pytest.raises(InputError, match="Task"):
        TabularEnv(make_four_rooms(), 1)
    with pytest.raises(InputError, match="has 0 flags"):
        # a four-rooms domain has no code-game flags for task 5's sets
        TabularEnv(make_four_rooms(), CURRICULUM[5])


# Built directly (not by `gymnasium.make`) the env has no spec, so check_env can only render
# the env's own mode and warns that it cannot make the others; that warning is expected here.
@pytest.mark.filterwarnings("ignore:.*Not able to test alternative render modes:UserWarning")
def test_tabular_env_wraps_any_domain_and_task():
    env = TabularEnv(
        make_code_game_world(password="CBA"), CURRICULUM[3], max_steps=40, render_mode="ansi"
    )
    check_env(env)
    assert env.max_steps == env.mdp.max_steps == 40


def test_grid_world_defaults():
    env = GridWorldEnv()
    assert env.observation_space.n == 121 and env.action_space.n == 4
    assert np.asarray(env.mdp.terminal).sum() == 1 and env.decode(
        int(np.flatnonzero(np.asarray(env.mdp.terminal))[0])
    ) == (11, 11)


def test_importing_npbrs_envs_does_not_import_gymnasium():
    code = "import sys, npbrs, npbrs.envs, npbrs.rl; print('gymnasium' in sys.modules)"
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == "False"
