"""Environments by name everywhere (issue #17): ``synth``, ``segment``, ``compare`` and
``show-options`` take any env `make_domain` accepts (``gymnasium:ID`` with
``--env-kwargs``), and the skills' reward features can be a domain's decoded variables.

Two NPBRS runs are compiled, each once per module (module fixtures): FrozenLake with
one-hot state features and Taxi with its 19 variable features; the compare run and the
Python API run have the Taxi run's shapes, so they reuse its compiled sweep.
"""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from npbrs.bphmm import footprint
from npbrs.bphmm.segment import RunSettings, SegmentationResult, SegmentProblem, segment
from npbrs.bphmm.state import NPBRSConfig
from npbrs.cli import main
from npbrs.commands import segment as segment_command
from npbrs.demos import (
    Demonstrations,
    load_demonstrations,
    load_demonstrations_on_env,
    save_demonstrations,
)
from npbrs.envs import free_running_mdp, make_domain
from npbrs.envs.features import reward_features
from npbrs.errors import InputError
from npbrs.experiments.compare import Setting, _job, compare
from npbrs.rl.options import Options
from npbrs.rl.trajectories import trajectories_from_lists
from npbrs.skills import OptionLibrary

FROZEN, TAXI = "gymnasium:FrozenLake-v1", "gymnasium:Taxi-v4"
SLIPPERY = '{"is_slippery": true}'
#: A tiny NPBRS run: 2 chains x (2 + 2) sweeps (the compare and API runs use the same).
RUN = ["--chains", "2", "--warmup", "2", "--samples", "2"]
#: `npbrs segment` runs a fixed number of sweeps with these (its default runs until converged)
SEGMENT_RUN = [*RUN, "--until-rhat", "none"]
SYNTH = ["--skills", "2", "--trajectories", "4", "--length", "8"]


def _one_line_error(capsys, command: str, message: str) -> str:
    err = capsys.readouterr().err
    assert err.startswith(f"npbrs {command}: error: "), err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err, err
    return err


@pytest.fixture(scope="module")
def frozen(tmp_path_factory):
    """Synthetic demonstrations on slippery FrozenLake (4 x 8 steps)."""
    path = tmp_path_factory.mktemp("frozen") / "demos.json"
    assert (
        main(["synth", "--env", FROZEN, "--env-kwargs", SLIPPERY, *SYNTH, "--out", str(path)]) == 0
    )
    return path


@pytest.fixture(scope="module")
def frozen_run(frozen):
    out = frozen.parent / "seg"
    assert main(["segment", str(frozen), "--env", FROZEN, *SEGMENT_RUN, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def taxi(tmp_path_factory):
    path = tmp_path_factory.mktemp("taxi") / "taxi.npz"
    assert main(["synth", "--env", TAXI, *SYNTH, "--out", str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def taxi_run(taxi):
    out = taxi.parent / "seg"
    assert (
        main(
            [
                "segment",
                str(taxi),
                "--env",
                TAXI,
                "--features",
                "variables",
                *SEGMENT_RUN,
                "--out",
                str(out),
            ]
        )
        == 0
    )
    return out


def _frozen_library(domain: dict) -> OptionLibrary:
    """One option on 4 x 4 FrozenLake: from anywhere, go right until state 3."""
    initiation = np.ones((1, 16), bool)
    termination = np.zeros((1, 16), np.float32)
    termination[0, 3] = 1.0
    return OptionLibrary(
        Options(initiation, np.full((1, 16), 2, np.int32), termination),
        ({"name": "right"},),
        num_actions=4,
        domain=domain,
    )


@pytest.fixture(scope="module")
def libraries(tmp_path_factory):
    root = tmp_path_factory.mktemp("libraries")
    recorded = _frozen_library({"env": FROZEN, "params": {"is_slippery": False}})
    return {
        "LIB": recorded.save(root / "recorded"),
        "BARE": _frozen_library({}).save(root / "bare"),
    }


# ---------------------------------------------------------------------- synth and segment


def test_synth_records_the_env_and_its_params(frozen):
    doc = json.loads(frozen.read_text())
    assert doc["env"] == FROZEN and doc["env_params"] == {"is_slippery": True}
    demos = load_demonstrations(frozen, make_domain(FROZEN, is_slippery=True))
    assert demos.trajectories.num_trajectories == 4 and demos.true_z is not None
    assert int(np.asarray(demos.trajectories.states).max()) < 16


def test_segment_a_gymnasium_file_records_its_domain(frozen_run, capsys):
    summary = json.loads((frozen_run / "summary.json").read_text())
    domain = {"env": FROZEN, "params": {"is_slippery": True}}  # from the file: no --env-kwargs
    assert summary["config"]["domain"] == domain
    assert summary["config"]["args"]["env"] == FROZEN
    assert summary["config"]["args"]["env_kwargs"] is None
    assert summary["config"]["reward_features"] == "states"
    assert SegmentationResult.load(frozen_run).domain == domain
    segments = json.loads((frozen_run / "segments.json").read_text())
    assert {len(skill["reward_weights"]) for skill in segments["skills"]} == {16}
    saved = load_demonstrations(frozen_run / "demonstrations.npz")
    assert (saved.env, saved.env_params) == (FROZEN, {"is_slippery": True})


@pytest.mark.parametrize(
    "env, message",
    [
        (
            [FROZEN, "--env-kwargs", '{"is_slippery": false}'],
            'was made with env parameters {"is_slippery": true}, not --env-kwargs '
            '{"is_slippery": false}',
        ),
        (["four-rooms"], "the demonstrations are for 'gymnasium:FrozenLake-v1', not 'four-rooms'"),
        ([TAXI], "the demonstrations are for 'gymnasium:FrozenLake-v1', not 'gymnasium:Taxi-v4'"),
    ],
)
def test_segment_refuses_another_env_or_other_params(env, message, frozen, tmp_path, capsys):
    out = tmp_path / "seg"
    assert main(["segment", str(frozen), "--env", *env, *SEGMENT_RUN, "--out", str(out)]) == 2
    _one_line_error(capsys, "segment", message)
    assert not out.exists()


def test_segment_takes_the_recorded_params_when_given_again(frozen, tmp_path, capsys, monkeypatch):
    """The same parameters as the file's are accepted (stopped by the memory guard here)."""
    monkeypatch.setattr(footprint, "available_memory", lambda: 2**20)
    out = tmp_path / "seg"
    assert (
        main(
            [
                "segment",
                str(frozen),
                "--env",
                FROZEN,
                "--env-kwargs",
                SLIPPERY,
                *SEGMENT_RUN,
                "--out",
                str(out),
            ]
        )
        == 2
    )
    _one_line_error(capsys, "segment", "would need about")
    assert not out.exists()


def _write_json(path, env, states, actions, params=None):
    doc = {
        "format": "npbrs-demonstrations",
        "version": 1,
        "env": env,
        "trajectories": [{"states": states, "actions": actions}],
    }
    if params is not None:
        doc["env_params"] = params
    path.write_text(json.dumps(doc))
    return path


def test_states_beyond_the_env_are_refused(taxi, tmp_path, capsys):
    handmade = _write_json(tmp_path / "frozen.json", FROZEN, [0, 4, 16], [1, 1])
    # a Taxi file relabelled as FrozenLake: its state ids run up to 499
    with np.load(taxi) as npz:
        arrays = {name: npz[name] for name in npz.files}
    arrays["env"], arrays["env_params"] = np.array(FROZEN), np.array("{}")
    relabelled = tmp_path / "relabelled.npz"
    np.savez(relabelled, **arrays)
    for path, bad in (
        (handmade, "trajectory 0: states[2] = 16"),
        (relabelled, "is not a state id (valid: integers 0..15)"),
    ):
        out = tmp_path / "seg"
        assert main(["segment", str(path), "--env", FROZEN, *SEGMENT_RUN, "--out", str(out)]) == 2
        _one_line_error(capsys, "segment", bad)
        assert not out.exists()


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_a_file_is_loaded_with_the_domain_of_its_own_params(suffix, tmp_path, capsys, monkeypatch):
    """An 8 x 8 FrozenLake file has states 16..63, which the default 4 x 4 map has not."""
    eight = make_domain(FROZEN, map_name="8x8")
    trajectories = trajectories_from_lists([np.array([0, 8, 63])], [np.array([1, 1])])
    path = save_demonstrations(
        tmp_path / f"demos{suffix}", Demonstrations(FROZEN, {"map_name": "8x8"}, trajectories)
    )
    with pytest.raises(InputError, match=f"the demonstrations are for '{FROZEN}', not '{TAXI}'"):
        load_demonstrations_on_env(path, TAXI)
    demos, domain = load_demonstrations_on_env(path, FROZEN)
    assert domain.num_states == 64 == eight.num_states and demos.env_params == {"map_name": "8x8"}
    with pytest.raises(
        InputError,
        match=r'made with env parameters \{"map_name": "8x8"\}, '
        r'not env_params \{"map_name": "4x4"\}',
    ):
        load_demonstrations_on_env(path, FROZEN, {"map_name": "4x4"})
    out = tmp_path / "seg"
    assert (
        main(
            [
                "segment",
                str(path),
                "--env",
                FROZEN,
                "--env-kwargs",
                '{"map_name": "4x4"}',
                "--out",
                str(out),
            ]
        )
        == 2
    )
    _one_line_error(capsys, "segment", "not --env-kwargs")
    # Loaded with the 8 x 8 domain: the run gets as far as the memory guard.
    monkeypatch.setattr(footprint, "available_memory", lambda: 2**20)
    assert main(["segment", str(path), "--env", FROZEN, "--out", str(out)]) == 2
    _one_line_error(capsys, "segment", "would need about")
    assert not out.exists()


@pytest.mark.parametrize("features, columns", [("states", 64), ("variables", 16)])
def test_the_memory_guard_counts_the_reward_features(
    features, columns, tmp_path, capsys, monkeypatch
):
    trajectories = trajectories_from_lists([np.array([0, 8, 63])], [np.array([1, 1])])
    path = save_demonstrations(
        tmp_path / "demos.json", Demonstrations(FROZEN, {"map_name": "8x8"}, trajectories)
    )
    seen = []

    def check(need, reduce):
        seen.append(need)
        raise InputError(f"stop ({reduce})")

    monkeypatch.setattr(segment_command, "check_footprint", check)
    assert (
        main(
            [
                "segment",
                str(path),
                "--env",
                FROZEN,
                "--features",
                features,
                *SEGMENT_RUN,
                "--out",
                str(tmp_path / "seg"),
            ]
        )
        == 2
    )
    _one_line_error(capsys, "segment", "--features)")
    base = footprint.segment_footprint(1, 2, 40, 2, 2)  # K_max may grow to 4 x 10
    assert seen == [base + segment_command.FEATURE_COPIES * 64 * columns * 4]


def test_segment_with_the_variables_of_taxi(taxi_run):
    result = SegmentationResult.load(taxi_run)
    assert result.reward_weights.shape[1] == 19  # 5 rows + 5 cols + 5 passenger + 4 dest.
    segments = json.loads((taxi_run / "segments.json").read_text())
    assert {len(skill["reward_weights"]) for skill in segments["skills"]} == {19}
    summary = json.loads((taxi_run / "summary.json").read_text())
    assert summary["config"]["reward_features"] == "variables"
    assert summary["config"]["domain"] == {"env": TAXI, "params": {}}


def test_segment_refuses_flag_features_on_taxi(taxi, tmp_path, capsys):
    out = tmp_path / "seg"
    assert (
        main(
            [
                "segment",
                str(taxi),
                "--env",
                TAXI,
                "--features",
                "cells+flags",
                *SEGMENT_RUN,
                "--out",
                str(out),
            ]
        )
        == 2
    )
    _one_line_error(
        capsys,
        "segment",
        "--features cells+flags: gymnasium:Taxi-v4: its "
        "variable 'passenger' is not a 0/1 flag; use the "
        "reward features 'variables'",
    )
    assert not out.exists()


def test_previous_run_with_other_features_is_refused(frozen, frozen_run, tmp_path, capsys):
    out = tmp_path / "seg"
    assert (
        main(
            [
                "segment",
                str(frozen),
                "--env",
                FROZEN,
                "--features",
                "variables",
                *SEGMENT_RUN,
                "--previous",
                str(frozen_run),
                "--out",
                str(out),
            ]
        )
        == 2
    )
    _one_line_error(
        capsys, "segment", "has reward weights over 16 features, not the 8 of --features variables"
    )
    assert not out.exists()


def test_the_python_api_segments_a_gymnasium_domain(taxi, taxi_run):
    domain = make_domain(TAXI)
    demos = load_demonstrations(taxi, domain)
    problem = SegmentProblem(
        demos.trajectories,
        free_running_mdp(domain),
        jnp.asarray(reward_features(domain, "variables")),
        reference_modes=demos.true_z,
        domain={"env": domain.name, "params": dict(domain.params)},
    )
    result = segment(
        problem, NPBRSConfig(), RunSettings(num_chains=2, num_samples=2, num_warmup=2, seed=1)
    )
    assert result.reward_weights.shape == (NPBRSConfig().max_skills, 19)
    assert result.modes.shape == (4, 8) and result.domain == {"env": TAXI, "params": {}}
    assert np.isfinite(result.log_joint)


# ---------------------------------------------------------------------- compare


def test_compare_on_a_gymnasium_env_records_its_params(taxi, taxi_run, tmp_path):
    out = tmp_path / "cmp"
    assert (
        main(
            [
                "compare",
                str(taxi),
                "--env",
                TAXI,
                "--setting",
                "v:reward_features=variables",
                "--seeds",
                "1",
                *RUN,
                "--out",
                str(out),
            ]
        )
        == 0
    )
    results = json.loads((out / "comparison.json").read_text())
    assert results["config"]["env"] == TAXI and results["config"]["env_params"] == {}
    assert [row["setting"] for row in results["rows"]] == ["v"]


def test_compare_refuses_flag_features_on_taxi(taxi, tmp_path, capsys):
    out = tmp_path / "cmp"
    assert (
        main(
            [
                "compare",
                str(taxi),
                "--env",
                TAXI,
                "--setting",
                "a:reward_features=tiles2",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    _one_line_error(
        capsys,
        "compare",
        "--setting a: gymnasium:Taxi-v4: its variable 'passenger' is not a 0/1 flag",
    )
    assert not out.exists()


def test_compare_api_refuses_other_params_than_the_demonstrations():
    trajectories = trajectories_from_lists([np.array([0, 1])], [np.array([2])])
    demos = Demonstrations(FROZEN, {"is_slippery": True}, trajectories)
    with pytest.raises(
        InputError,
        match=r'made with env parameters \{"is_slippery": true\}, '
        r'not env_params \{"is_slippery": false\}',
    ):
        compare(demos, FROZEN, ["a"], env_params={"is_slippery": False})
    with pytest.raises(InputError, match=r"state ids must lie in \[0, 16\)"):
        compare(
            Demonstrations(
                FROZEN, {}, trajectories_from_lists([np.array([0, 16])], [np.array([2])])
            ),
            FROZEN,
            ["a"],
        )


def test_jobs_carry_the_env_params_as_plain_json():
    """A worker rebuilds the domain from them: tuples become lists, the model is the same."""
    desc = ("SFFF", "FHFH", "FFFH", "HFFG")
    trajectories = trajectories_from_lists([np.array([0, 1])], [np.array([2])])
    job = _job(Setting("a"), Demonstrations(FROZEN, {"desc": desc}, trajectories), 3)
    assert (job["env"], job["env_params"]) == (FROZEN, {"desc": list(desc)})
    assert json.loads(json.dumps(job["env_params"])) == job["env_params"]
    rebuilt = make_domain(job["env"], **job["env_params"])
    assert np.array_equal(rebuilt.next_states, make_domain(FROZEN).next_states)


# ---------------------------------------------------------------------- show-options


def test_show_options_draws_a_gymnasium_library(libraries, tmp_path, capsys):
    out = tmp_path / "options.png"
    assert main(["show-options", str(libraries["LIB"]), "--env", FROZEN, "--out", str(out)]) == 0
    assert out.stat().st_size > 5_000 and "1 option" in capsys.readouterr().out
    assert (
        main(
            [
                "show-options",
                str(libraries["BARE"]),
                "--env",
                FROZEN,
                "--env-kwargs",
                '{"is_slippery": false}',
                "--out",
                str(out),
            ]
        )
        == 0
    )


def test_show_options_refuses_other_params(libraries, tmp_path, capsys):
    out = tmp_path / "OUT" / "x.png"
    assert (
        main(
            [
                "show-options",
                str(libraries["LIB"]),
                "--env",
                FROZEN,
                "--env-kwargs",
                SLIPPERY,
                "--out",
                str(out),
            ]
        )
        == 2
    )
    _one_line_error(
        capsys,
        "show-options",
        'was made with env parameters {"is_slippery": false}, not --env-kwargs',
    )
    assert not out.parent.exists()


# ---------------------------------------------------------------------- bad input, every command

BAD_ENVS = [
    (["gymnasium:Nope-v0"], "gymnasium:Nope-v0: Environment `Nope` doesn't exist"),
    (["gymnasium:CartPole-v1"], "gymnasium:CartPole-v1 publishes no tabular model"),
    (["gymnasium:Blackjack-v1"], "gymnasium:Blackjack-v1 publishes no tabular model"),
    (
        ["mars"],
        "argument --env: 'mars'; valid: grid-world, four-rooms, code-game-world, or gymnasium:ID",
    ),
    (
        [FROZEN, "--env-kwargs", "{is_slippery: true}"],
        "argument --env-kwargs: must be a JSON object, got '{is_slippery: true}'",
    ),
    ([FROZEN, "--env-kwargs", "[1]"], "argument --env-kwargs: must be a JSON object, got '[1]'"),
    (
        [FROZEN, "--env-kwargs", '{"foo": 1}'],
        "gymnasium:FrozenLake-v1 rejects the keyword arguments {'foo': 1}",
    ),
]
COMMANDS = {
    "synth": lambda paths: ["synth", *SYNTH, "--out", str(paths["out"] / "demos.json")],
    "segment": lambda paths: [
        "segment",
        str(paths["demos"]),
        *SEGMENT_RUN,
        "--out",
        str(paths["out"]),
    ],
    "compare": lambda paths: [
        "compare",
        str(paths["demos"]),
        "--setting",
        "a",
        *RUN,
        "--out",
        str(paths["out"]),
    ],
    "show-options": lambda paths: [
        "show-options",
        str(paths["BARE"]),
        "--out",
        str(paths["out"] / "x.png"),
    ],
}


@pytest.mark.parametrize("command", list(COMMANDS))
@pytest.mark.parametrize("env, message", BAD_ENVS, ids=[" ".join(e) for e, _ in BAD_ENVS])
def test_bad_env_prints_one_line_and_exits_2(
    command, env, message, frozen, libraries, tmp_path, capsys
):
    paths = {"out": tmp_path / "OUT", "demos": frozen, **libraries}
    assert main([*COMMANDS[command](paths), "--env", *env]) == 2
    _one_line_error(capsys, command, message)
    assert not paths["out"].exists()  # nothing written
