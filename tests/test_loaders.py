"""Strict loaders: every file a user hands to npbrs is loaded exactly as written or refused
with one `InputError` naming the file (issue 18, items 3 and 4).

Demonstrations, `SegmentationResult` folders, ``posterior.nc`` for ``npbrs diagnose`` and
option libraries are written here by hand, small and damaged; nothing here compiles a JAX
program (the CLI refusals come before any sampling).
"""

import errno
import json
import os

import arviz as az
import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from npbrs.bphmm.segment import SegmentationResult
from npbrs.bphmm.state import MOVES, NPBRSConfig
from npbrs.cli import main
from npbrs.demos import FORMAT, Demonstrations, load_demonstrations, save_demonstrations
from npbrs.envs import make_four_rooms
from npbrs.envs.registry import make_domain
from npbrs.errors import InputError
from npbrs.rl.options import Options
from npbrs.rl.trajectories import trajectories_from_lists
from npbrs.skills.library import JSON_NAME, OptionLibrary

DOMAIN = make_four_rooms()  # 104 states, 4 actions
INT32_MAX = 2**31 - 1


def document(*trajectories, **fields):
    """A demonstrations JSON document of four-rooms (one short trajectory by default)."""
    items = list(trajectories) or [{"states": [0, 1, 2], "actions": [1, 1]}]
    return {"format": FORMAT, "version": 1, "env": "four-rooms", "trajectories": items, **fields}


def write_json(tmp_path, doc, name="demos.json"):
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def npz_arrays(**changes):
    """The arrays of a demonstrations .npz (two trajectories, the second one step shorter)."""
    arrays = {
        "states": np.array([[0, 1, 2], [5, 6, 6]]),
        "actions": np.array([[1, 1], [3, 0]]),
        "lengths": np.array([2, 1]),
        "env": np.array("four-rooms"),
    }
    arrays.update(changes)
    return {k: v for k, v in arrays.items() if v is not None}


def write_npz(tmp_path, name="demos.npz", **changes):
    path = tmp_path / name
    with open(path, "wb") as f:
        np.savez(f, **npz_arrays(**changes))
    return path


def refused(path, domain=DOMAIN) -> str:
    """The message of the `InputError` loading ``path`` raises: one line naming the file."""
    with pytest.raises(InputError) as info:
        load_demonstrations(path, domain)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


# ---------------------------------------------------------------------- item 3: JSON values


@pytest.mark.parametrize(
    "value, shown",
    [
        (2**32 + 5, "4294967301"),  # wrapped to 5 by the int32 cast
        (29.7, "29.7"),  # truncated to 29
        (29.0, "29.0"),  # integral, still a float
        ("30", '"30"'),
        (True, "true"),
        (None, "null"),
        ([3], "[3]"),
        (104, "104"),  # one past the last state of four-rooms
        (-1, "-1"),
        (2**63, "9223372036854775808"),  # an OverflowError traceback before
        (2**64, "18446744073709551616"),
    ],
)
def test_a_json_state_that_is_not_a_state_id_is_refused_naming_it(tmp_path, value, shown):
    path = write_json(
        tmp_path,
        document(
            {"states": [0, 1, 2], "actions": [1, 1]}, {"states": [4, value, 6], "actions": [0, 2]}
        ),
    )
    message = refused(path)
    assert f"trajectory 1: states[1] = {shown} is not a state id (valid: integers 0..103)" in (
        message
    )


def test_without_a_domain_ids_are_bounded_by_int32(tmp_path):
    path = write_json(tmp_path, document({"states": [0, INT32_MAX + 1, 2], "actions": [1, 1]}))
    assert f"states[1] = {INT32_MAX + 1} is not a state id (valid: integers 0..{INT32_MAX})" in (
        refused(path, None)
    )
    path = write_json(tmp_path, document({"states": [0, INT32_MAX, 2], "actions": [1, 1]}))
    assert int(load_demonstrations(path).trajectories.states[0, 1]) == INT32_MAX


@pytest.mark.parametrize(
    "field, values, message",
    [
        ("actions", [True, 1], ": actions[0] = true is not an action id (valid: integers 0..3)"),
        ("actions", [1, 4], ": actions[1] = 4 is not an action id"),
        ("true_z", [0, 1.5], ": true_z[1] = 1.5 is not a skill label"),
        ("true_z", [0.0, 1], ": true_z[0] = 0.0 is not a skill label"),
        ("true_z", [0, -1], ": true_z[1] = -1 is not a skill label"),
        ("true_z", [0, "1"], ': true_z[1] = "1" is not a skill label'),
        ("true_z", [0], " has 2 actions but 1 true_z entries"),
        ("states", [0, 1], ": states must be one longer than actions"),
        ("states", "012", ': states must be a list of integers, got "012"'),
        ("observations", [[1, 1], [1.5, 2], [1, 3]], ": observations[1] = [1.5, 2] is not a list"),
        ("extra", [1], ": unknown field 'extra'"),
    ],
)
def test_json_fields_are_strict(tmp_path, field, values, message):
    item = {"states": [0, 1, 2], "actions": [1, 1], "true_z": [0, 1]}
    if field == "observations":
        del item["states"]
    item[field] = values
    assert f"trajectory 0{message}" in refused(write_json(tmp_path, document(item)))


@pytest.mark.parametrize(
    "text, message",
    [
        ('{"states": [0, Infinity, 2], "actions": [1, 1]}', "Infinity is not a JSON number"),
        ('{"states": [0, NaN, 2], "actions": [1, 1]}', "NaN is not a JSON number"),
        ('{"states": [0, 1e999, 2], "actions": [1, 1]}', "1e999 is too large"),
    ],
)
def test_non_finite_json_numbers_are_refused(tmp_path, text, message):
    path = tmp_path / "demos.json"
    path.write_text(
        json.dumps(document()).replace('{"states": [0, 1, 2], "actions": [1, 1]}', text)
    )
    assert message in refused(path)


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"version": True}, "version true is not 1"),
        ({"version": 1.0}, "version 1.0 is not 1"),
        ({"env": ["four-rooms"]}, "unknown env"),  # a TypeError (unhashable) before
        ({"env_params": [0.1]}, "env_params: env parameters must be a dict"),
        ({"env_params": None}, "env_params: env parameters must be a dict"),
        ({"env_params": {"slip": "abc"}}, "env_params: slip must be a number in [0, 1], got 'abc'"),
        ({"env_params": {"slip": True}}, "env_params: slip must be a number"),
        ({"env_params": {"slip": 2}}, "env_params: slip must lie in [0, 1]"),
        ({"env_params": {"rooms": 5}}, "env_params: unknown parameter 'rooms' of four-rooms"),
        ({"comment": "x"}, "unknown field 'comment'"),
    ],
)
def test_json_document_fields_are_strict(tmp_path, fields, message):
    assert message in refused(write_json(tmp_path, document(**fields)), None)


def test_true_z_labels_are_relabelled_in_order_and_stay_small(tmp_path):
    """A label of 10**6 grew the state file with the largest label (400 MB)."""
    path = write_json(
        tmp_path,
        document(
            {"states": [0, 1, 2], "actions": [1, 1], "true_z": [10**6, 7]},
            {"states": [3, 4], "actions": [2], "true_z": [40]},
        ),
    )
    demos = load_demonstrations(path, DOMAIN)
    np.testing.assert_array_equal(demos.true_z, [[2, 0], [1, -1]])
    assert demos.true_z.dtype == np.int32


def test_true_z_for_some_trajectories_only_is_refused(tmp_path):
    path = write_json(
        tmp_path,
        document(
            {"states": [0, 1], "actions": [1], "true_z": [0]}, {"states": [3, 4], "actions": [2]}
        ),
    )
    assert "trajectory 1 has no true_z" in refused(path)


def test_observation_tuples_are_decoded_exactly(tmp_path):
    cells = [list(DOMAIN.decode(s)) for s in (0, 1, 2)]
    path = write_json(tmp_path, document({"observations": cells, "actions": [1, 1]}))
    demos = load_demonstrations(path, DOMAIN)
    np.testing.assert_array_equal(demos.trajectories.states, [[0, 1, 2]])


def test_states_and_observations_given_together_must_agree(tmp_path):
    cells = [list(DOMAIN.decode(s)) for s in (0, 1, 2)]
    item = {"states": [0, 1, 2], "observations": cells, "actions": [1, 1]}
    demos = load_demonstrations(write_json(tmp_path, document(item)), DOMAIN)
    np.testing.assert_array_equal(demos.trajectories.states, [[0, 1, 2]])
    other = dict(item, observations=[cells[0], cells[1], cells[1]])
    assert (
        f"trajectory 0: observations[2] = {cells[1]} does not match states[2] = 2, whose "
        f"observation is {cells[2]} (row, col)"
    ) in refused(write_json(tmp_path, document(other)))
    short = dict(item, observations=cells[:2])
    assert "trajectory 0 has 3 states but 2 observations" in refused(
        write_json(tmp_path, document(short))
    )
    assert (
        "observations[0] = [0, 0] does not match"
        in refused(  # a wall: no state at all
            write_json(tmp_path, document(dict(item, observations=[[0, 0], *cells[1:]])))
        )
    )
    assert "observation tuples need the env" in refused(write_json(tmp_path, document(item)), None)


def test_npz_observations_are_checked_against_the_states(tmp_path):
    states = npz_arrays()["states"]
    observations = DOMAIN.state_table[states].copy()
    observations[1, 2] = -5  # padding (trajectory 1 has one action): ignored
    demos = load_demonstrations(write_npz(tmp_path, observations=observations), DOMAIN)
    np.testing.assert_array_equal(demos.trajectories.states, [[0, 1, 2], [5, 6, 6]])
    wrong = observations.copy()
    wrong[1, 1, 0] += 1
    assert "trajectory 1: observations[1] = " in refused(write_npz(tmp_path, observations=wrong))
    huge = observations.clip(0).astype(np.uint64)
    huge[0, 2, 1] += np.uint64(2**64 - 2**32)  # a cast to int32 would give the same value
    assert "trajectory 0: observations[2] = " in refused(write_npz(tmp_path, observations=huge))
    assert "observations must be int[N, T+1, F] = int[2, 3, 2] (F: row, col)" in refused(
        write_npz(tmp_path, observations=observations[..., :1])
    )
    assert "observations must be an integer array" in refused(
        write_npz(tmp_path, observations=observations.astype(float))
    )
    assert "observation tuples need the env" in refused(
        write_npz(tmp_path, observations=observations), None
    )


@pytest.mark.parametrize("name", ["demos.json", "demos.npz"])
def test_saved_observations_are_the_decoded_states_and_load_back(tmp_path, name):
    trajectories = trajectories_from_lists(
        [np.array([0, 1, 2]), np.array([5, 6])], [np.array([1, 1]), np.array([3])]
    )
    path = save_demonstrations(
        tmp_path / name, Demonstrations("four-rooms", {}, trajectories), observations=True
    )
    if name.endswith(".json"):
        written = [item["observations"] for item in json.loads(path.read_text())["trajectories"]]
        assert written == [[list(DOMAIN.decode(s)) for s in row] for row in ([0, 1, 2], [5, 6])]
    else:
        with np.load(path) as arrays:
            np.testing.assert_array_equal(
                arrays["observations"], DOMAIN.state_table[[[0, 1, 2], [5, 6, 6]]]
            )
    demos = load_demonstrations(path, DOMAIN)
    np.testing.assert_array_equal(demos.trajectories.states, [[0, 1, 2], [5, 6, 6]])


def test_the_python_api_refuses_ids_an_int32_cast_would_change():
    with pytest.raises(InputError, match="trajectory 0: states must fit in int32"):
        trajectories_from_lists([np.array([0, 2**32 + 5])], [np.array([1])])
    with pytest.raises(
        InputError, match="trajectory 0: actions must be integers, got dtype float64"
    ):
        trajectories_from_lists([[0, 1]], [[1.7]])


# ---------------------------------------------------------------------- item 3: NPZ values


@pytest.mark.parametrize(
    "name, value",
    [
        ("states", np.array([[0, 1.5, 2], [5, 6, 6]])),
        ("states", np.array([[0, 1, 2], [5, 6, 6]], bool)),
        ("states", np.array([[0, 1, 2], [5, 6, 6]], complex)),
        ("states", np.array([["0", "1", "2"], ["5", "6", "6"]])),
        ("actions", np.array([[True, True], [False, False]])),
        ("lengths", np.array([2.0, 1.0])),  # a TypeError (slice indices) before
        ("true_z", np.array([[0.0, 1.0], [1.0, 0.0]])),
    ],
)
def test_npz_arrays_of_a_non_integer_dtype_are_refused(tmp_path, name, value):
    path = write_npz(tmp_path, **{name: value})
    assert f"{name} must be an integer array, got dtype {value.dtype}" in refused(path)


@pytest.mark.parametrize(
    "changes, message",
    [
        (
            {"states": np.array([[0, 2**32 + 5, 2], [5, 6, 6]])},
            "trajectory 0: states[1] = 4294967301 is not a state id (valid: integers 0..103)",
        ),
        (
            {"states": np.array([[0, 1, 2], [5, 6, 6]], np.uint64) + np.uint64(2**63)},
            "trajectory 0: states[0] = 9223372036854775808 is not a state id",
        ),
        (
            {"actions": np.array([[1, 1], [-3, 0]])},
            "trajectory 1: actions[0] = -3 is not an action",
        ),
        ({"true_z": np.array([[0, -2], [1, 0]])}, "trajectory 0: true_z[1] = -2 is not a skill"),
        (
            {"lengths": np.array([2, 3])},
            "trajectory 1: lengths[1] = 3 is not a length (valid: 1..2)",
        ),
        ({"lengths": np.array([0, 1])}, "trajectory 0: lengths[0] = 0 is not a length"),
        ({"lengths": np.array([2])}, "lengths must be int[N] = int[2]"),
        ({"true_z": np.array([[0, 1]])}, "true_z must have the shape of actions (2, 2)"),
        (
            {"states": np.zeros((0, 3), int), "actions": np.zeros((0, 2), int), "lengths": None},
            "holds no trajectories",
        ),  # a ValueError (min of nothing) before
        ({"env": np.array(["four-rooms"])}, "env must be a string array"),
        ({"env_params": np.array("{slip: 0.1")}, "env_params is not valid JSON"),
        ({"env_params": np.array("[0.1]")}, "env_params: env parameters must be a dict"),
        ({"env_params": np.array('{"slip": "abc"}')}, "env_params: slip must be a number"),
        ({"env_params": np.array('{"seed": 3}')}, "env_params: unknown parameter 'seed'"),
        ({"env": None}, "missing array 'env'"),
        ({"rewards": np.zeros((2, 2))}, "unknown field 'rewards'"),
    ],
)
def test_npz_values_are_strict(tmp_path, changes, message):
    assert message in refused(write_npz(tmp_path, **changes))


def test_npz_padding_is_ignored_and_the_rest_loaded_as_written(tmp_path):
    path = write_npz(
        tmp_path,
        states=np.array([[0, 1, 2], [5, 6, -9]], np.int8),
        true_z=np.array([[3, 9], [3, 65535]], np.uint16),
    )
    demos = load_demonstrations(path, DOMAIN)
    np.testing.assert_array_equal(demos.trajectories.states, [[0, 1, 2], [5, 6, 6]])
    np.testing.assert_array_equal(demos.trajectories.lengths, [2, 1])
    np.testing.assert_array_equal(demos.true_z, [[0, 1], [0, -1]])


# ---------------------------------------------------------------------- item 4: damaged files


def damaged_npz(tmp_path, kind, name="demos.npz"):
    path = write_npz(tmp_path, name=name)
    data = path.read_bytes()
    path.write_bytes(
        {"truncated": data[: len(data) // 2], "garbage": b"\x00garbage" * 50, "empty": b""}[kind]
    )
    return path


@pytest.mark.parametrize("kind", ["truncated", "garbage", "empty"])
def test_a_damaged_demonstrations_npz_is_one_input_error(tmp_path, kind):
    message = refused(damaged_npz(tmp_path, kind))
    assert "not a valid .npz archive" in message and "pickle" not in message


def test_a_zip_of_something_else_is_no_npz(tmp_path):
    import zipfile

    path = tmp_path / "demos.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("states.npy", b"not an array")
        archive.writestr("notes.txt", "hello")
    assert "not a valid .npz archive" in refused(path)


def test_an_npz_with_a_pickled_array_is_refused_without_unpickling(tmp_path):
    path = tmp_path / "demos.npz"
    np.savez(path, **npz_arrays(states=np.array([[0, 1, 2], [5, 6, 6]], object)))
    assert "not a valid .npz archive" in refused(path)


def test_make_domain_checks_its_parameters():
    with pytest.raises(InputError, match="slip must be a number in \\[0, 1\\], got 'abc'"):
        make_domain("four-rooms", slip="abc")
    with pytest.raises(InputError, match="unknown parameter 'rooms' of grid-world"):
        make_domain("grid-world", rooms=4)
    with pytest.raises(InputError, match="password must be a string"):
        make_domain("code-game-world", password=123)
    assert make_domain("four-rooms", slip=0, password="ABC").params == {"slip": 0.0}


def test_a_plain_npy_under_an_npz_name_is_no_npz(tmp_path):
    path = tmp_path / "demos.npz"
    with open(path, "wb") as f:
        np.save(f, np.zeros(3))
    assert "not a valid .npz archive" in refused(path)


# ---------------------------------------------------------------------- segmentation folders


def tiny_result(chains=2, draws=6, n=3, steps=5, k=2) -> SegmentationResult:
    """A `SegmentationResult` built by hand (no sampling): what `save` writes."""
    rng = np.random.default_rng(0)
    modes = rng.integers(0, k, (n, steps)).astype(np.int32)
    features = np.zeros((n, k), bool)
    features[np.arange(n)[:, None], modes] = True
    scalars = {name: rng.gamma(2.0, size=(chains, draws)) for name in ("mass", "alpha", "kappa")}
    return SegmentationResult(
        config=NPBRSConfig(max_skills=k),
        run={"num_chains": chains},
        features=features,
        modes=modes,
        reward_weights=rng.normal(size=(k, 4)).astype(np.float32),
        lengths=np.full(n, steps, np.int32),
        frozen=np.zeros(n, bool),
        mass=1.0,
        alpha=1.0,
        kappa=10.0,
        log_joint=-12.5,
        draws={
            "log_joint": rng.normal(size=(chains, draws)).astype(np.float32),
            "num_skills": rng.integers(1, 3, (chains, draws)),
            "skills_per_trajectory": rng.integers(1, 3, (chains, draws, n)),
            "segments_per_trajectory": rng.integers(1, 3, (chains, draws, n)),
            **scalars,
        },
        proposed=np.ones((chains, draws, len(MOVES)), np.int32),
        accepted=np.ones((chains, draws, len(MOVES)), np.int32),
        domain={"env": "four-rooms", "params": {"slip": 0.0}},
    )


@pytest.fixture(scope="module")
def saved_result(tmp_path_factory):
    directory = tmp_path_factory.mktemp("result")
    tiny_result().save(directory)
    return directory


@pytest.fixture
def result_dir(saved_result, tmp_path):
    directory = tmp_path / "run"
    directory.mkdir()
    for name in ("state.json", "state.npz", "posterior.nc"):
        (directory / name).write_bytes((saved_result / name).read_bytes())
    return directory


def load_refused(directory, name) -> str:
    with pytest.raises(InputError) as info:
        SegmentationResult.load(directory)
    message = str(info.value)
    assert "\n" not in message and str(directory / name) in message
    return message


def test_a_saved_result_loads_back(result_dir):
    loaded, original = SegmentationResult.load(result_dir), tiny_result()
    for name in ("features", "modes", "reward_weights", "lengths", "frozen"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(original, name))
    assert loaded.log_joint == original.log_joint and loaded.config == original.config


@pytest.mark.parametrize("kind", ["truncated", "garbage", "empty"])
def test_a_damaged_state_npz_is_one_input_error(result_dir, kind):
    damaged = damaged_npz(result_dir.parent, kind, name="damaged.npz")
    (result_dir / "state.npz").write_bytes(damaged.read_bytes())
    message = load_refused(result_dir, "state.npz")
    assert "not a valid .npz archive" in message and "pickle" not in message


def rewrite_state(directory, **changes):
    with np.load(directory / "state.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays.update(changes)
    with open(directory / "state.npz", "wb") as f:
        np.savez(f, **{k: v for k, v in arrays.items() if v is not None})


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"lengths": np.full(3, 5.0)}, "lengths must be an array of integers (1-d)"),
        ({"modes": np.full((3, 5), 7)}, "modes must be skill slots in [0, 2)"),
        ({"frozen": np.zeros(4, bool)}, "frozen has shape (4,)"),
        ({"draw_num_skills": np.zeros((2, 5))}, "draw_num_skills has shape (2, 5)"),
        (
            {"draw_mass": np.array(["x"] * 12).reshape(2, 6)},
            "draw_mass must be an array of numbers",
        ),
        ({"features": None}, "missing arrays features"),
        ({"notes": np.zeros(1)}, "unknown arrays notes"),
    ],
)
def test_state_npz_arrays_are_checked(result_dir, changes, message):
    rewrite_state(result_dir, **changes)
    assert message in load_refused(result_dir, "state.npz")


def edit_meta(directory, edit):
    path = directory / "state.json"
    meta = json.loads(path.read_text())
    path.write_text(json.dumps(edit(meta)))


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda meta: [meta], "not an npbrs segmentation state (a JSON object), got a list"),
        (lambda meta: {k: v for k, v in meta.items() if k != "scalars"}, "field 'scalars'"),
        (lambda meta: {**meta, "config": "K=2"}, "field 'config' is missing or not a JSON object"),
        (
            lambda meta: {**meta, "scalars": {**meta["scalars"], "mass": "1"}},
            "scalars.mass = '1' is not a finite number",
        ),
        (lambda meta: {**meta, "schema_version": True}, "schema_version True is not 1"),
        (
            lambda meta: {**meta, "config": {**meta["config"], "concentration": "abc"}},
            "invalid NPBRS config",
        ),  # a ValueError traceback before
    ],
)
def test_state_json_is_checked(result_dir, edit, message):
    edit_meta(result_dir, edit)
    assert message in load_refused(result_dir, "state.json")


def test_nan_in_state_json_is_refused(result_dir):
    path = result_dir / "state.json"
    path.write_text(path.read_text().replace('"log_joint": -12.5', '"log_joint": NaN'))
    assert "NaN is not a JSON number" in load_refused(result_dir, "state.json")


def demos_file(tmp_path):
    return write_json(tmp_path, document({"states": [0, 1, 2], "actions": [1, 1]}))


@pytest.mark.parametrize("damaged", ["state.npz", "demonstrations.npz"])
def test_segment_previous_with_a_damaged_file_is_one_line_and_exit_2(
    result_dir, tmp_path, capsys, damaged
):
    (result_dir / "demonstrations.npz").write_bytes(write_npz(tmp_path).read_bytes())
    (result_dir / damaged).write_bytes(b"\x80\x04garbage" * 20)  # pickle-like garbage
    out = tmp_path / "out"
    code = main(
        [
            "segment",
            str(demos_file(tmp_path)),
            "--env",
            "four-rooms",
            "--out",
            str(out),
            "--previous",
            str(result_dir),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert f"{result_dir / damaged}: not a valid .npz archive" in err and "pickle" not in err
    assert not out.exists()


def test_segment_refuses_a_wrapped_state_id_before_sampling(tmp_path, capsys):
    path = write_json(tmp_path, document({"states": [0, 2**32 + 5, 2], "actions": [1, 1]}))
    out = tmp_path / "out"
    code = main(["segment", str(path), "--env", "four-rooms", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert f"{path}: trajectory 0: states[1] = 4294967301 is not a state id" in err
    assert not out.exists()


# ---------------------------------------------------------------------- posterior.nc writes


def test_concurrent_saves_into_one_folder_use_their_own_temporaries(result_dir, monkeypatch):
    """A second writer finishing while the first writes: with one fixed temporary name the
    second moved the first's file away (22 of 30 concurrent saves failed)."""
    original, written = az.InferenceData.to_netcdf, []

    def to_netcdf(idata, filename, *args, **kwargs):
        written.append(os.path.basename(filename))
        path = original(idata, filename, *args, **kwargs)
        if len(written) == 1:
            tiny_result().save(result_dir)  # the other writer, start to end
        return path

    monkeypatch.setattr(az.InferenceData, "to_netcdf", to_netcdf)
    tiny_result().save(result_dir)
    assert len(set(written)) == 2 and ".posterior.nc.tmp" not in written
    assert all(name.startswith(".posterior.nc.") and name.endswith(".tmp") for name in written)
    assert sorted(p.name for p in result_dir.iterdir()) == [
        "posterior.nc",
        "state.json",
        "state.npz",
    ]
    assert "posterior" in az.from_netcdf(str(result_dir / "posterior.nc")).groups()


@pytest.mark.parametrize(
    "failure", [RuntimeError("NetCDF: HDF error"), OSError(errno.EDQUOT, "Disk quota exceeded")]
)
def test_a_failed_posterior_write_names_the_final_file(result_dir, monkeypatch, failure):
    before = (result_dir / "posterior.nc").read_bytes()

    def to_netcdf(idata, filename, *args, **kwargs):
        with open(filename, "wb") as f:
            f.write(b"half a file")
        raise failure

    monkeypatch.setattr(az.InferenceData, "to_netcdf", to_netcdf)
    with pytest.raises(OSError) as info:
        tiny_result().save(result_dir)
    err = info.value
    assert err.errno == (getattr(failure, "errno", None) or errno.ENOSPC)
    assert err.filename == str(result_dir / "posterior.nc") and ".tmp" not in str(err)
    assert err.__suppress_context__
    assert (result_dir / "posterior.nc").read_bytes() == before
    assert not [p.name for p in result_dir.iterdir() if p.name.endswith(".tmp")]


def test_the_saved_posterior_has_the_permissions_of_a_plain_write(tmp_path):
    mask = os.umask(0o022)
    try:
        tiny_result().save(tmp_path)
    finally:
        os.umask(mask)
    assert ((tmp_path / "posterior.nc").stat().st_mode & 0o777) == 0o644


# ---------------------------------------------------------------------- diagnose, library


def write_netcdf(directory, groups):
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "posterior.nc"
    for k, (group, variables) in enumerate(groups.items()):
        xr.Dataset(variables).to_netcdf(
            path, group=group, mode="a" if k else "w", engine="h5netcdf"
        )
    return directory


DRAWS = ("chain", "draw")
LP = {"lp": (DRAWS, np.zeros((2, 20)))}


@pytest.mark.parametrize(
    "groups, message",
    [
        ({"posterior": {"log_joint": (DRAWS, np.zeros((2, 20)))}}, "no sample_stats group"),
        ({"sample_stats": {"lp": (DRAWS, np.zeros((2, 20)))}}, "no posterior group"),
        (
            {"posterior": {"log_joint": ("x", np.zeros(20))}, "sample_stats": LP},
            "posterior.log_joint must be numbers with dims (chain, draw)",
        ),
        (
            {"posterior": {"log_joint": (DRAWS, np.full((2, 20), "a"))}, "sample_stats": LP},
            "posterior.log_joint must be numbers",
        ),
        (
            {
                "posterior": {"log_joint": (DRAWS, np.zeros((2, 20)))},
                "sample_stats": {"accept_rate_flip": (DRAWS, np.full((2, 20), "a"))},
            },
            "sample_stats.accept_rate_flip must be numbers",
        ),
    ],
)
def test_diagnose_refuses_a_posterior_without_what_it_reports(tmp_path, capsys, groups, message):
    run = write_netcdf(tmp_path / "run", groups)
    assert main(["diagnose", str(run)]) == 2
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and "Traceback" not in captured.err
    assert f"{run / 'posterior.nc'}: {message}" in captured.err


def test_nan_in_library_json_is_one_input_error(tmp_path):
    options = Options(
        np.ones((1, 3), bool), np.zeros((1, 3), np.int32), np.full((1, 3), 0.5, np.float32)
    )
    OptionLibrary(options, ({"name": "o"},), 2, settings={"epsilon": 0.25}).save(tmp_path)
    path = tmp_path / JSON_NAME
    path.write_text(path.read_text().replace('"epsilon": 0.25', '"epsilon": NaN'))
    with pytest.raises(InputError, match=f"{path}: not valid JSON \\(NaN is not a JSON number"):
        OptionLibrary.load(tmp_path)


# ---------------------------------------------------------------------- the property


BAD_VALUES = [
    29.7,
    29.0,
    -0.0,
    "30",
    True,
    False,
    None,
    [1],
    {"s": 1},
    -1,
    104,
    2**31,
    2**32 + 5,
    2**63,
    2**64,
    float("inf"),
    float("nan"),
    1e300,
]
SAVED_DTYPES = [np.float64, np.bool_, np.complex128, np.str_, np.uint64, np.int8, np.int16]


@st.composite
def base_documents(draw):
    """A valid JSON document: 1-4 trajectories of 1-5 actions, true_z (with label gaps) for
    all or none."""
    labels = draw(st.lists(st.integers(0, INT32_MAX), min_size=1, max_size=3, unique=True))
    with_z = draw(st.booleans())
    items = []
    for _ in range(draw(st.integers(1, 4))):
        length = draw(st.integers(1, 5))
        item = {
            "states": draw(st.lists(st.integers(0, 103), min_size=length + 1, max_size=length + 1)),
            "actions": draw(st.lists(st.integers(0, 3), min_size=length, max_size=length)),
        }
        if with_z:
            item["true_z"] = draw(
                st.lists(st.sampled_from(labels), min_size=length, max_size=length)
            )
        items.append(item)
    doc = document(*items)
    if draw(st.booleans()):
        doc["env_params"] = {"slip": draw(st.sampled_from([0.0, 0.1, 1]))}
    return doc


FIELDS = ("states", "actions", "true_z")


def mutate_json(data, doc):
    """One random change of ``doc`` (in place): a bad value, a missing or unknown field, a
    ragged sequence, a bad version or env_params."""
    items = doc["trajectories"]
    item = data.draw(st.sampled_from(items))
    kind = data.draw(
        st.sampled_from(
            [
                "value",
                "value",
                "delete",
                "ragged",
                "unknown",
                "version",
                "env_params",
                "no_trajectories",
            ]
        )
    )
    field = data.draw(st.sampled_from([f for f in FIELDS if f in item]))
    if kind == "value":
        position = data.draw(st.integers(0, len(item[field]) - 1))
        item[field][position] = data.draw(st.sampled_from(BAD_VALUES) | st.integers(-5, 110))
    elif kind == "delete":
        del item[field]
    elif kind == "ragged":
        if data.draw(st.booleans()) or len(item[field]) == 1:
            item[field].append(data.draw(st.integers(0, 3)))
        else:
            item[field].pop()
    elif kind == "unknown":
        item["rewards"] = [0.0]
    elif kind == "version":
        doc["version"] = data.draw(st.sampled_from([True, 1.0, 2, "1", None]))
    elif kind == "env_params":
        doc["env_params"] = data.draw(
            st.sampled_from(
                [
                    [0.1],
                    None,
                    "slip",
                    {"slip": "abc"},
                    {"slip": True},
                    {"slip": 1.5},
                    {"foo": 1},
                    {"slip": float("nan")},
                ]
            )
        )
    else:
        doc["trajectories"] = data.draw(st.sampled_from([[], None, {}]))


def real_steps(demos) -> np.ndarray:
    """bool[N, T], `Trajectories.mask` in NumPy (the JAX one compiles for every shape)."""
    lengths = np.asarray(demos.trajectories.lengths)
    return np.arange(demos.trajectories.max_length)[None, :] < lengths[:, None]


def is_id(value, highest) -> bool:
    return type(value) is int and 0 <= value <= highest


def assert_loaded_as_written(demos, doc, highest_state, highest_action):
    """The loaded demonstrations are the document's, id for id (true_z up to the loader's
    order-preserving relabelling); every id in the document is a JSON integer in range."""
    items = doc["trajectories"]
    states = np.asarray(demos.trajectories.states)
    actions = np.asarray(demos.trajectories.actions)
    assert demos.trajectories.num_trajectories == len(items)
    assert np.asarray(demos.trajectories.lengths).tolist() == [len(i["actions"]) for i in items]
    for i, item in enumerate(items):
        n = len(item["actions"])
        assert all(is_id(v, highest_state) for v in item["states"])
        assert all(is_id(v, highest_action) for v in item["actions"])
        assert states[i, : n + 1].tolist() == item["states"]
        assert actions[i, :n].tolist() == item["actions"]
    if demos.true_z is None:
        assert not any("true_z" in item for item in items)
        return
    labels = [v for item in items for v in item["true_z"]]
    assert all(is_id(v, INT32_MAX) for v in labels)
    _, expected = np.unique(labels, return_inverse=True)
    real = real_steps(demos)
    assert demos.true_z[real].tolist() == expected.tolist() and (demos.true_z[~real] == -1).all()


def to_npz_arrays(doc) -> dict:
    """The document as .npz arrays, the padding filled with junk the loader must ignore."""
    items = doc["trajectories"]
    steps = max(len(item["actions"]) for item in items)
    arrays = {
        "states": np.full((len(items), steps + 1), -7),
        "actions": np.full((len(items), steps), 99),
        "lengths": np.array([len(i["actions"]) for i in items]),
    }
    if "true_z" in items[0]:
        arrays["true_z"] = np.full((len(items), steps), -3)
    for i, item in enumerate(items):
        for field in arrays:
            if field != "lengths":
                arrays[field][i, : len(item[field])] = item[field]
    arrays["env"] = np.array(doc["env"])
    if "env_params" in doc:
        arrays["env_params"] = np.array(json.dumps(doc["env_params"]))
    return arrays


def mutate_npz(data, arrays):
    """One random change of the arrays (in place): a dtype, a value, a length, a shape, a
    missing or unknown array, the env or its parameters."""
    kind = data.draw(
        st.sampled_from(
            [
                "dtype",
                "value",
                "value",
                "length",
                "delete",
                "unknown",
                "shape",
                "empty",
                "env",
                "env_params",
            ]
        )
    )
    field = data.draw(st.sampled_from([f for f in (*FIELDS, "lengths") if f in arrays]))
    if arrays[field].dtype != np.int64 and kind in ("dtype", "value", "length"):
        return  # changed already
    if kind == "dtype":  # int8 and int16 wrap large labels: the file then holds those
        arrays[field] = arrays[field].astype(data.draw(st.sampled_from(SAVED_DTYPES)))
    elif kind == "value" and field != "lengths":
        if 0 in arrays[field].shape:
            return
        row = data.draw(st.integers(0, arrays[field].shape[0] - 1))
        column = data.draw(st.integers(0, arrays[field].shape[1] - 1))
        arrays[field][row, column] = data.draw(
            st.sampled_from([-1, 104, 4, 2**31, 2**32 + 5, 2**62]) | st.integers(-3, 110)
        )
    elif kind in ("value", "length"):
        if arrays["lengths"].dtype != np.int64 or not len(arrays["lengths"]):
            return
        row = data.draw(st.integers(0, len(arrays["lengths"]) - 1))
        arrays["lengths"][row] = data.draw(st.integers(-1, arrays["actions"].shape[1] + 1))
    elif kind == "delete":
        del arrays[field]
    elif kind == "unknown":
        arrays["rewards"] = np.zeros(3)
    elif kind == "shape":
        arrays[field] = arrays[field][:, :-1] if arrays[field].ndim == 2 else arrays[field][1:]
    elif kind == "empty":
        for name in (*FIELDS, "lengths"):
            if name in arrays:
                arrays[name] = arrays[name][:0]
    elif kind == "env":
        arrays["env"] = data.draw(
            st.sampled_from(
                [np.array(["four-rooms"]), np.array(5), np.array("mars"), np.array(b"four-rooms")]
            )
        )
    else:
        arrays["env_params"] = np.array(
            data.draw(
                st.sampled_from(
                    ["{", "[1]", '{"slip": "abc"}', '{"x": 1}', "NaN", '{"slip": 1e999}', "null"]
                )
            )
        )


def assert_npz_loaded_as_written(demos, arrays, highest_state, highest_action):
    """The loaded demonstrations are the arrays' real steps exactly (true_z up to the
    order-preserving relabelling), and the arrays were of integer dtypes with ids in range."""
    for name in (*FIELDS, "lengths"):
        if name in arrays:
            assert arrays[name].dtype.kind in "iu"
    lengths = arrays.get("lengths", np.full(len(arrays["actions"]), arrays["actions"].shape[1]))
    assert np.asarray(demos.trajectories.lengths).tolist() == lengths.tolist()
    states = np.asarray(demos.trajectories.states)
    actions = np.asarray(demos.trajectories.actions)
    labels = []
    for i, n in enumerate(lengths):
        written_states, written_actions = arrays["states"][i, : n + 1], arrays["actions"][i, :n]
        assert ((written_states >= 0) & (written_states <= highest_state)).all()
        assert ((written_actions >= 0) & (written_actions <= highest_action)).all()
        assert states[i, : n + 1].tolist() == written_states.tolist()
        assert actions[i, :n].tolist() == written_actions.tolist()
        if "true_z" in arrays:
            labels.extend(arrays["true_z"][i, :n].tolist())
    if "true_z" not in arrays:
        assert demos.true_z is None
        return
    assert all(0 <= v <= INT32_MAX for v in labels)
    _, expected = np.unique(labels, return_inverse=True)
    assert demos.true_z[real_steps(demos)].tolist() == expected.tolist()


@settings(
    max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(doc=base_documents(), data=st.data())
def test_every_generated_file_is_loaded_as_written_or_refused(tmp_path, doc, data):
    as_npz = data.draw(st.booleans(), label="npz")
    with_domain = data.draw(st.booleans(), label="with the domain")
    domain, highest = (DOMAIN, (103, 3)) if with_domain else (None, (INT32_MAX, INT32_MAX))
    mutations = data.draw(st.integers(0, 3), label="mutations")
    if as_npz:
        arrays = to_npz_arrays(doc)
        for _ in range(mutations):
            if all(name in arrays for name in ("states", "actions", "lengths")) and len(
                arrays["lengths"]
            ):
                mutate_npz(data, arrays)
        path = tmp_path / "demos.npz"
        with open(path, "wb") as f:
            np.savez(f, **arrays)
    else:
        for _ in range(mutations):
            if (
                isinstance(doc["trajectories"], list)
                and doc["trajectories"]
                and all(
                    isinstance(item, dict) and any(f in item for f in FIELDS)
                    for item in doc["trajectories"]
                )
            ):
                mutate_json(data, doc)
        path = tmp_path / "demos.json"
        path.write_text(json.dumps(doc))
    try:
        demos = load_demonstrations(path, domain)
    except InputError as err:
        assert mutations > 0, f"a valid file was refused: {err}"
        assert str(path) in str(err) and "\n" not in str(err)
        return
    if as_npz:
        assert_npz_loaded_as_written(demos, arrays, *highest)
    else:
        assert_loaded_as_written(demos, doc, *highest)
