"""Every public path under 64-bit JAX (``jax_enable_x64``): learners, planners, IRL fits,
rollouts, the option build and the NPBRS sampler run and give finite results in the dtypes
they promise, and the learners, rollouts, planners and MaxEnt fits give a float32 problem
its 32-bit results bit for bit.

x64 is a process-wide flag that must not reach the other tests, so the paths run in two fresh
subprocesses side by side (the NPBRS run, the longest to compile, alone in one), each calling
`_run_paths` of this module after turning x64 on, one line of output per path. In them JAX's
lossy-scatter FutureWarning is an error (a float64 or int64 value written into a float32 or
int32 array, which JAX will refuse in future releases).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

TESTS = Path(__file__).resolve().parent
F32, F64, I32 = np.dtype("float32"), np.dtype("float64"), np.dtype("int32")

# --------------------------------------------------------------------------------------------
# The paths, run inside an x64 subprocess (`_run_paths`). Each stores the results of its
# float32 problems in ``out``; with ``x64`` it also runs float64 ones (the 32-bit comparison
# below runs the float32 part again in the pytest process, where x64 is off).


def _domains():
    from npbrs.envs import StateSet, Task, make_four_rooms, make_grid_world, make_mdp

    grid, rooms = make_grid_world(), make_four_rooms()
    goal = Task("goal", StateSet(None), StateSet((11, 11)), max_steps=60)
    return grid, make_mdp(grid, goal), rooms, make_mdp(rooms, goal)


def _wide(mdp):
    """The MDP with float64 probabilities and rewards."""
    import jax
    import jax.numpy as jnp

    return jax.tree.map(
        lambda x: jnp.asarray(x, jnp.float64) if jnp.issubdtype(x.dtype, jnp.floating) else x, mdp
    )


def _check(x, dtype=None):
    x = np.asarray(x)
    assert np.all(np.isfinite(x)), "not finite"
    assert dtype is None or x.dtype == dtype, f"dtype {x.dtype}, expected {dtype}"


def _planning(out, x64=True):
    from npbrs.rl import value_iteration

    _, grid_mdp, _, _ = _domains()
    plan = value_iteration(grid_mdp, 0.9)
    _check(plan.values, F32), _check(plan.q_values, F32), _check(plan.policy, I32)
    out["values"] = plan.values
    if x64:
        plan = value_iteration(_wide(grid_mdp), 0.9)
        _check(plan.values, F64), _check(plan.q_values, F64), _check(plan.policy, I32)


def _learning(out, x64=True):
    from npbrs.rl import LearnerConfig, hallway_options, train_seeds, value_iteration

    _, grid_mdp, rooms, rooms_mdp = _domains()
    for learner in ("smdp", "intra-option"):
        curves = train_seeds(
            [0, 1], rooms_mdp, hallway_options(rooms), LearnerConfig(episodes=3, learner=learner)
        )
        _check(curves.q_values, F32), _check(curves.returns, F32)
        _check(curves.steps, I32), _check(curves.decisions, I32)
        out[f"q_{learner}"], out[f"steps_{learner}"] = curves.q_values, curves.steps
    if not x64:
        return
    # no options, float64 dynamics and a float64 starting table: float64 values and returns
    wide = _wide(grid_mdp)
    start = value_iteration(wide, 0.9).q_values
    curves = train_seeds([0], wide, None, LearnerConfig(episodes=3, learner="intra-option"), start)
    _check(curves.q_values, F64), _check(curves.returns, F64), _check(curves.steps, I32)


def _demonstrations():
    """Epsilon-greedy rollouts with the hallway options on four-rooms."""
    import jax
    import jax.numpy as jnp

    from npbrs.rl import hallway_options, rollout

    _, _, rooms, rooms_mdp = _domains()
    return rollout(
        jax.random.key(0),
        rooms_mdp,
        jnp.zeros((rooms.num_states, 12)),
        3,
        options=hallway_options(rooms),
        epsilon=0.2,
    )


def _rollouts(out, x64=True):
    import jax

    from npbrs.rl import rollout, value_iteration

    _, grid_mdp, _, _ = _domains()
    problems = [("options", _demonstrations())]
    if x64:  # float64 dynamics and Q-values; the trajectories are float32 and int32 still
        wide = _wide(grid_mdp)
        q_values = value_iteration(wide, 0.9).q_values
        problems.append(("wide", rollout(jax.random.key(0), wide, q_values, 3, epsilon=0.2)))
    for name, demos in problems:
        _check(demos.rewards, F32), _check(demos.states, I32), _check(demos.actions, I32)
        _check(demos.lengths, I32), _check(demos.decisions, I32)
        assert int(demos.lengths.min()) >= 1
        out[f"states_{name}"], out[f"decisions_{name}"] = demos.states, demos.decisions


def _maxent(out, x64=True):
    import jax.numpy as jnp

    from npbrs.irl import MaxEntConfig, maxent_irl
    from npbrs.rl import SoftVIConfig, soft_value_iteration

    _, _, rooms, rooms_mdp = _domains()
    soft = soft_value_iteration(rooms_mdp, jnp.asarray(rooms.features[:, 0]), SoftVIConfig())
    _check(soft.values, F32), _check(soft.log_policy, F32)
    out["soft_values"] = soft.values
    problems = [(rooms_mdp, F32, "exact")]
    if x64:  # float64 dynamics and features: a float64 fit
        problems.append((_wide(rooms_mdp), F64, "feature-matching"))
    demos = _demonstrations()
    for mdp, dtype, gradient in problems:
        config = MaxEntConfig(max_iterations=3, gradient=gradient, prior_std=1.0)
        fit = maxent_irl(mdp, jnp.asarray(rooms.features, dtype), demos, config)
        _check(fit.weights, dtype), _check(fit.rewards, dtype), _check(fit.log_likelihood)
        out[f"weights_{gradient}"] = fit.weights


def _linear(out, x64=True):
    from npbrs.irl import LinearIRLConfig, l1_penalty_threshold, linear_irl
    from npbrs.rl import value_iteration

    _, grid_mdp, _, _ = _domains()
    policy = np.asarray(value_iteration(grid_mdp, 0.9).policy)
    result = linear_irl(grid_mdp, policy, LinearIRLConfig(discount=0.5, l1_penalty=1.0))
    _check(result.rewards)
    if x64:
        _check(l1_penalty_threshold(_wide(grid_mdp), policy, 0.5))
    out["linear_rewards"] = result.rewards


def _skills(out, x64=True):
    import jax.numpy as jnp

    from handmade_skills import DOMAIN, INPUTS, MDP, PLANS, UNUSED, segmentation_of
    from npbrs.envs import StateSet, Task, make_mdp
    from npbrs.rl import LearnerConfig, train_seeds
    from npbrs.skills import OptionsConfig, build_options

    segmentation, trajectories = segmentation_of(PLANS, extra_features=[UNUSED])
    build = build_options(
        segmentation,
        trajectories,
        MDP,
        jnp.asarray(DOMAIN.features),
        INPUTS,
        OptionsConfig(initiation_reach=0.9),
    )
    options = build.library.options
    assert build.library.num_options == 2, build.library.num_options
    _check(options.termination, F32), _check(options.policy, I32)
    task = Task("t", StateSet("bottom-right"), StateSet("bottom-left"), max_steps=60)
    curves = train_seeds([0], make_mdp(DOMAIN, task), options, LearnerConfig(episodes=2))
    _check(curves.q_values, F32)
    out["option_policy"] = options.policy


def _bphmm(out, x64=True):
    import jax

    from npbrs.bphmm import NPBRSConfig, initial_state, prepare_data, simulate
    from npbrs.bphmm.segment import RunSettings, SegmentProblem, segment
    from npbrs.rl import SoftVIConfig, trajectories_from_lists
    from ring_mdp import ring_mdp

    mdp, features = ring_mdp(4, max_steps=20), np.eye(4, dtype=np.float32)
    moves = np.random.default_rng(0).choice([-1, 0, 1], (4, 6))  # actions left, stay, right
    states = [np.cumsum(np.r_[s, row]) % 4 for s, row in enumerate(moves)]
    demos = trajectories_from_lists(states, [row + 1 for row in moves])
    config = NPBRSConfig(max_skills=2, soft_vi=SoftVIConfig(discount=0.5), data_window=3)
    data = prepare_data(jax.random.key(0), demos, mdp, features, config)
    state = initial_state(jax.random.key(1), data, config)
    # the sampler is float32 and int32 throughout (bool features, PRNG keys aside)
    for name, x in (*data._asdict().items(), *state._asdict().items()):
        for leaf in jax.tree.leaves(x):
            assert np.dtype(leaf.dtype) not in (F64, np.dtype("int64")), (name, leaf.dtype)
    _check(state.log_joint, F32), _check(state.reward_weights, F32)
    # one chain run sequentially, K_max fixed: the smallest program to compile (6 s less
    # than a vmapped chain, another 5 s less than K_max = 3)
    result = segment(
        SegmentProblem(demos, mdp, features),
        config,
        RunSettings(
            num_chains=1,
            num_warmup=2,
            num_samples=2,
            block_size=2,
            chain_method="sequential",
            max_skills_limit=2,
        ),
    )
    _check(result.log_joint), _check(result.draws["log_joint"], F32)
    _check(result.reward_weights, F32), _check(result.modes, I32)
    assert result.modes.shape == (4, 6)
    _check(result.draws["log_likelihood"], F32), _check(result.switch_probabilities, F32)
    # the model's predictive branch (prior-predictive demonstrations)
    simulated, truth = simulate(
        jax.random.key(2), mdp, features, config, 2, 4, sites={"features": np.ones((2, 2), bool)}
    )
    _check(simulated.states, I32), _check(simulated.actions, I32), _check(truth["modes"], I32)


PATHS = {
    "planning": _planning,
    "learning": _learning,
    "rollouts": _rollouts,
    "maxent": _maxent,
    "linear": _linear,
    "skills": _skills,
    "bphmm": _bphmm,
}
# The NPBRS run in one subprocess, the rest in the other.
GROUPS = (("bphmm",), tuple(name for name in PATHS if name != "bphmm"))
# The paths whose float32 results are compared with the 32-bit ones.
COMPARED = ("planning", "learning", "rollouts", "maxent")


def _run_paths(names, npz_path):
    """Run ``names`` (x64 already on), print ``<name> ok`` or ``<name> FAIL <error>`` for
    each (tracebacks to stderr), and save what they stored to ``npz_path``."""
    import traceback
    import warnings

    import jax

    assert jax.config.jax_enable_x64
    warnings.filterwarnings("error", message="scatter inputs have incompatible types")
    out = {}
    for name in names:
        started = time.perf_counter()
        try:
            PATHS[name](out)
        except Exception as error:  # one line per path, the next path still runs
            traceback.print_exc()
            first = (str(error).strip().splitlines() or [""])[0]
            print(f"{name} FAIL {type(error).__name__}: {first}", flush=True)
        else:
            print(f"{name} ok ({time.perf_counter() - started:.1f} s)", flush=True)
    np.savez(npz_path, **{key: np.asarray(value) for key, value in out.items()})


_LAUNCH = """
import sys
import jax
jax.config.update("jax_enable_x64", True)
sys.path.insert(0, {tests!r})
import test_x64
test_x64._run_paths({names!r}, {npz!r})
"""

# --------------------------------------------------------------------------------------------
# The tests (32-bit, in the pytest process).


@pytest.fixture(scope="module")
def x64_runs(tmp_path_factory):
    """({path name: its outcome line}, the paths' stored arrays, the subprocesses' stderr) from
    the two subprocesses, and the 32-bit results of `COMPARED`, computed here meanwhile."""
    folder = tmp_path_factory.mktemp("x64")
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("JAX_ENABLE_X64", None)
    runs = []
    for k, names in enumerate(GROUPS):
        npz, out, err = (folder / f"group{k}.{ext}" for ext in ("npz", "out", "err"))
        code = _LAUNCH.format(tests=str(TESTS), names=list(names), npz=str(npz))
        with open(out, "w") as stdout, open(err, "w") as stderr:
            process = subprocess.Popen(
                [sys.executable, "-c", code], env=env, cwd=TESTS, stdout=stdout, stderr=stderr
            )
        runs.append((process, npz, out, err))
    expected = {}
    try:
        for name in COMPARED:
            PATHS[name](expected, x64=False)
        for process, *_ in runs:
            process.wait(timeout=600)
    finally:
        for process, *_ in runs:
            process.kill()  # a no-op once it has exited
            process.wait()
    lines, stored, logs = {}, {}, []
    for _, npz, out, err in runs:
        logs.append(err.read_text()[-4000:])
        for line in out.read_text().splitlines():
            name, _, outcome = line.partition(" ")
            if name in PATHS:
                lines[name] = outcome
        if npz.exists():
            with np.load(npz) as arrays:
                stored.update({key: arrays[key] for key in arrays.files})
    return lines, stored, "\n".join(logs), expected


@pytest.mark.parametrize("path", list(PATHS))
def test_path_runs_under_x64(x64_runs, path):
    lines, _, log, _ = x64_runs
    assert path in lines, f"the subprocess died before {path}:\n{log}"
    assert lines[path].startswith("ok"), f"{path}: {lines[path]}\n{log}"


def test_float32_problems_give_their_32_bit_results_under_x64(x64_runs):
    """Under x64 the learners, rollouts, planners and fits keep a float32 problem in float32,
    with the same random draws: the same calls in this 32-bit process give the same arrays,
    bit for bit."""
    lines, stored, log, expected = x64_runs
    assert all(lines.get(name, "").startswith("ok") for name in COMPARED), log
    assert set(expected) <= set(stored), sorted(set(expected) - set(stored))
    for key, value in expected.items():
        np.testing.assert_array_equal(stored[key], np.asarray(value), err_msg=key)
