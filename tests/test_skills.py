"""Options from skills (one-class SVMs), merging, the option library and its file format.

The segmentations here are hand-made (`handmade_skills`), so every test knows its skills.
"""

import hashlib
import json
import os
import pickle

import jax.numpy as jnp
import matplotlib.pyplot
import numpy as np
import pytest

from handmade_skills import (
    CORNER,
    DOMAIN,
    HALLWAY,
    INPUTS,
    K_MAX,
    MDP,
    PLANS,
    STARTS,
    TO_CORNER,
    TO_HALLWAY,
    UNUSED,
    segmentation_of,
    shortest_path,
)
from npbrs.envs import StateSet, Task, make_grid_world, make_mdp
from npbrs.errors import InputError
from npbrs.rl import LearnerConfig, Options, hallway_options, train_seeds
from npbrs.rl.trajectories import trajectories_from_lists
from npbrs.skills import (
    OptionLibrary,
    OptionsConfig,
    build_options,
    duplicate_groups,
    fit_region,
    initiation_starts,
    merge_duplicates,
    option_outcomes,
    state_starts,
)
from npbrs.skills.figures import plot_library
from npbrs.skills.library import JSON_NAME, NPZ_NAME


@pytest.fixture(scope="module")
def built():
    segmentation, trajectories = segmentation_of(PLANS, extra_features=[UNUSED])
    tasks = ["task 1"] * len(PLANS)
    return build_options(
        segmentation,
        trajectories,
        MDP,
        jnp.asarray(DOMAIN.features),
        INPUTS,
        trajectory_tasks=tasks,
    )


def option_index(build, slot):
    return next(k for k, p in enumerate(build.library.provenance) if slot in p["skills"])


# ------------------------------------------------------------------ one-class SVM regions


def test_initiation_set_contains_its_training_start_states_up_to_nu(built):
    library = built.library
    assert library.num_options == 2  # the unused slot had no segments and was skipped
    assert built.skipped == [{"skill": UNUSED, "reason": "no segments"}]
    for slot in (TO_HALLWAY, TO_CORNER):
        starts = built.segments[slot].start_states
        inside = np.asarray(library.options.initiation)[option_index(built, slot)][starts]
        assert inside.mean() >= 1 - OptionsConfig().nu, (slot, inside.mean())
    # the hallway skill's only start is the hallway: that cell, and nothing far from it
    initiation = np.asarray(library.options.initiation)[option_index(built, TO_CORNER)]
    assert initiation[DOMAIN.encode(HALLWAY)]
    assert initiation.sum() <= 5


def test_initiation_from_whole_segments_covers_their_paths(built):
    """initiation="segments": the SVM sees every state a segment acts in (distinct states,
    weighted by their counts), so the option can be called part-way along its paths."""
    segmentation, trajectories = segmentation_of(PLANS, extra_features=[UNUSED])
    along = build_options(
        segmentation,
        trajectories,
        MDP,
        jnp.asarray(DOMAIN.features),
        INPUTS,
        OptionsConfig(initiation="segments"),
    )
    states = np.asarray(trajectories.states)
    for slot in (TO_HALLWAY, TO_CORNER):
        segs = along.segments[slot]
        acting = np.concatenate(
            [states[i, f:e] for i, f, e in zip(segs.trajectory, segs.first, segs.stop, strict=True)]
        )
        initiation = np.asarray(along.library.options.initiation)[option_index(along, slot)]
        assert initiation[acting].mean() >= 1 - OptionsConfig().nu, slot
        if slot == TO_CORNER:  # its only start is the hallway: now its whole path
            starts_only = np.asarray(built.library.options.initiation)[option_index(built, slot)]
            assert initiation[acting].mean() > starts_only[acting].mean() + 0.5
    with pytest.raises(InputError, match="initiation must be one of starts, segments"):
        OptionsConfig(initiation="everywhere")


def test_nu_bounds_the_fraction_of_training_points_outside_any_region():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(200, 2)) * 2.0
    for nu in (0.05, 0.1, 0.3):
        region = fit_region(points, points, nu, 0.5).region(1e-3)
        assert 1 - region.mean() <= nu + 0.02, nu


def test_termination_is_a_probability_higher_at_segment_ends_than_at_starts(built):
    termination = np.asarray(built.library.options.termination)
    assert termination.dtype == np.float32
    assert np.all(np.isfinite(termination)) and termination.min() >= 0 and termination.max() <= 1
    for slot in (TO_HALLWAY, TO_CORNER):
        beta = termination[option_index(built, slot)]
        segs = built.segments[slot]
        assert np.all(beta[segs.end_states] > beta[segs.start_states])
        assert beta[segs.end_states].min() >= 0.99  # inside the end-state region
        assert beta[segs.start_states].max() < 0.05


def test_termination_is_monotone_in_the_svm_score():
    points = np.array([[2.0, 2.0], [2.0, 3.0], [3.0, 2.0]])
    grid = np.array([(r, c) for r in range(6) for c in range(6)], float)
    fitted = fit_region(points, grid, 0.1, 0.5)
    beta = fitted.membership(10.0)
    order = np.argsort(fitted.decision)
    assert np.all(np.diff(beta[order]) >= 0)
    assert np.all(beta[fitted.decision >= 0] == 1.0)


# ------------------------------------------------------------------ policies


def test_hand_made_skills_yield_options_that_reach_their_end_states(built):
    library = built.library
    for slot in (TO_HALLWAY, TO_CORNER):
        k = option_index(built, slot)
        segs = built.segments[slot]
        one = Options(*(np.asarray(a)[k : k + 1] for a in library.options))
        outcomes = option_outcomes(one, MDP, 100, state_starts(segs.start_states, MDP.num_states))
        reached = outcomes.end[0, np.arange(segs.num_segments), segs.end_states]
        assert reached.min() >= 0.95, (slot, reached.min())
        # and about as fast as the demonstrations did
        assert np.all(outcomes.duration[0] <= segs.lengths + 1.0)


def test_option_outcomes_match_the_hallway_options_exactly():
    options = hallway_options(DOMAIN)  # beta is 0 or 1: durations are path lengths
    start = DOMAIN.encode((11, 11))
    outcomes = option_outcomes(options, MDP, 100, state_starts([start], MDP.num_states))
    # "bottom-right -> right hallway" is option 6, "-> bottom hallway" option 7
    assert outcomes.end[6, 0, DOMAIN.encode((7, 9))] == pytest.approx(1.0)
    assert outcomes.duration[6, 0] == pytest.approx(len(shortest_path((11, 11), (7, 9))[1]))
    assert outcomes.duration[7, 0] == pytest.approx(len(shortest_path((11, 11), (10, 6))[1]))
    assert np.allclose(outcomes.end.sum(axis=2), 1.0)
    capped = option_outcomes(options, MDP, 3, state_starts([start], MDP.num_states))
    assert capped.duration[6, 0] == pytest.approx(3.0)  # max_option_steps ends it


def test_the_learner_takes_a_library_directly(built):
    mdp = make_mdp(
        DOMAIN, Task("t", StateSet("bottom-right"), StateSet("bottom-left"), max_steps=200)
    )
    curves = train_seeds([0, 1], mdp, built.library.options, LearnerConfig(episodes=3))
    assert curves.q_values.shape == (2, DOMAIN.num_states, 4 + built.library.num_options)


# ------------------------------------------------------------------ merging, settings


def test_duplicate_options_are_merged_with_their_provenance():
    copies = [(start, [(5, HALLWAY)]) for start in STARTS]  # slot 5 = slot 1's reward
    segmentation, trajectories = segmentation_of(PLANS + copies)
    tasks = ["task 1"] * len(PLANS) + ["task 2"] * len(copies)
    build = build_options(
        segmentation, trajectories, MDP, DOMAIN.features, INPUTS, trajectory_tasks=tasks
    )
    assert build.library.num_options == 2
    assert build.merged == [{"kept": "skill 1", "merged": ["skill 5"]}]
    record = build.library.provenance[option_index(build, TO_HALLWAY)]
    assert record["skills"] == [1, 5] and record["merged_from"] == ["skill 1", "skill 5"]
    # (the one-step walk from (10, 7) is shorter than min_segment_length = 2)
    kept = len(STARTS) - 1
    assert record["segments_per_task"] == {"task 1": kept, "task 2": kept}
    unmerged = build_options(
        segmentation,
        trajectories,
        MDP,
        DOMAIN.features,
        INPUTS,
        OptionsConfig(merge_duplicates=False),
    )
    assert unmerged.library.num_options == 3
    again, records = merge_duplicates(unmerged.library, MDP)
    assert again.num_options == 2 and len(records) == 1
    # beta of the merged option terminates wherever either did
    k1, k5 = option_index(unmerged, 1), option_index(unmerged, 5)
    expected = np.maximum(*(np.asarray(unmerged.library.options.termination)[[k1, k5]]))
    np.testing.assert_array_equal(np.asarray(again.options.termination)[0], expected)


def test_censored_segment_ends_can_be_left_out_of_the_termination_fit():
    # Skill 1 walks to the hallway and its demonstration stops there (task A: censored), or
    # walks on through the hallway to the corner (task B). Under "uncensored" the hallway
    # ends are no termination evidence, since skill 1 is seen acting in the hallway.
    plans = [(start, [(TO_HALLWAY, HALLWAY)]) for start in STARTS] + [
        (start, [(TO_HALLWAY, HALLWAY), (TO_HALLWAY, CORNER)]) for start in STARTS
    ]
    segmentation, trajectories = segmentation_of(plans)
    hallway, corner = DOMAIN.encode(HALLWAY), DOMAIN.encode(CORNER)

    def beta(termination):
        build = build_options(
            segmentation,
            trajectories,
            MDP,
            DOMAIN.features,
            INPUTS,
            OptionsConfig(termination=termination),
        )
        return np.asarray(build.library.options.termination)[option_index(build, TO_HALLWAY)]

    every_end, uncensored = beta("ends"), beta("uncensored")
    assert every_end[hallway] == pytest.approx(1.0) and every_end[corner] == pytest.approx(1.0)
    assert uncensored[corner] == pytest.approx(1.0) and uncensored[hallway] < 0.01
    # an end where the skill hands over to another is not censored: it stays
    switching = segmentation_of(
        [(s, [(TO_HALLWAY, HALLWAY), (TO_CORNER, CORNER)]) for s in STARTS] + plans[len(STARTS) :]
    )
    build = build_options(
        *switching, MDP, DOMAIN.features, INPUTS, OptionsConfig(termination="uncensored")
    )
    kept = np.asarray(build.library.options.termination)[option_index(build, TO_HALLWAY)]
    assert kept[hallway] == pytest.approx(1.0)
    with pytest.raises(InputError, match="termination must be one of ends, uncensored"):
        OptionsConfig(termination="last")


def test_options_sharing_only_their_start_and_first_step_are_not_merged():
    # Both start at (10, 10) and step left; one goes on to the hallway (10, 6), the other
    # turns up into the room. Equal on the initiation set, different where they act next.
    start = DOMAIN.encode((10, 10))
    to_hallway = np.full(DOMAIN.num_states, 3, np.int32)  # 3 = left everywhere
    turns_up = to_hallway.copy()
    turns_up[DOMAIN.encode((10, 9))] = 0  # up, one step in
    initiation = np.zeros((3, DOMAIN.num_states), bool)
    initiation[:, start] = True
    termination = np.zeros((3, DOMAIN.num_states), np.float32)
    termination[:, DOMAIN.encode(HALLWAY)] = 1.0
    differs_off_path = to_hallway.copy()
    differs_off_path[DOMAIN.encode((8, 8))] = 0  # never reached from (10, 10) going left
    options = Options(initiation, np.stack([to_hallway, turns_up, differs_off_path]), termination)
    assert DOMAIN.next_states[start, 3, 0] == DOMAIN.encode((10, 9))
    assert duplicate_groups(options, MDP) == [[0, 2], [1]]
    # past a certain termination the policies may differ
    stops_early = termination.copy()
    stops_early[:, DOMAIN.encode((10, 9))] = 1.0
    assert duplicate_groups(Options(initiation, options.policy, stops_early), MDP) == [[0, 1, 2]]


def test_minimum_segments_and_segment_length_are_settings(built):
    segmentation, trajectories = segmentation_of(PLANS)
    few = build_options(
        segmentation,
        trajectories,
        MDP,
        DOMAIN.features,
        INPUTS,
        OptionsConfig(min_segments=len(PLANS) + 1),
    )
    assert few.library.num_options == 0 and len(few.skipped) == 2
    assert "min_segments" in few.skipped[0]["reason"]
    # the corner leg is 6 actions long: requiring 7 drops that skill
    long = build_options(
        segmentation,
        trajectories,
        MDP,
        DOMAIN.features,
        INPUTS,
        OptionsConfig(min_segment_length=7),
    )
    reasons = {r["skill"]: r["reason"] for r in long.skipped}
    assert reasons[TO_CORNER].startswith(f"0 of its {len(PLANS)} segments have at least 7")
    for bad in (
        {"nu": 0.0},
        {"nu": 1.5},
        {"rbf_gamma": -1.0},
        {"min_segments": 0},
        {"min_segment_length": 1.5},
        {"termination_sharpness": float("nan")},
    ):
        with pytest.raises(InputError, match=next(iter(bad))):
            OptionsConfig(**bad)


def test_bad_segmentations_are_rejected_with_the_problem_named():
    segmentation, trajectories = segmentation_of(PLANS, extra_features=[UNUSED])
    with pytest.raises(InputError, match="skill slot 4 has no segments"):
        build_options(segmentation, trajectories, MDP, DOMAIN.features, INPUTS, skills=[UNUSED])
    with pytest.raises(InputError, match="out of range"):
        build_options(segmentation, trajectories, MDP, DOMAIN.features, INPUTS, skills=[K_MAX])
    fewer = trajectories_from_lists([[0, 1]], [[1]])
    with pytest.raises(InputError, match="covers 20 trajectories"):
        build_options(segmentation, fewer, MDP, DOMAIN.features, INPUTS)
    with pytest.raises(InputError, match="SVM inputs"):
        build_options(segmentation, trajectories, MDP, DOMAIN.features, INPUTS[:10])
    segmentation.features[0, TO_HALLWAY] = False
    with pytest.raises(InputError, match="not in its feature row"):
        build_options(segmentation, trajectories, MDP, DOMAIN.features, INPUTS)


# ------------------------------------------------------------------ the library's files


def test_save_load_round_trips_exactly(built, tmp_path):
    library = built.library
    library.save(tmp_path / "lib")
    loaded = OptionLibrary.load(
        tmp_path / "lib",
        num_states=DOMAIN.num_states,
        num_actions=4,
        domain={"env": "four-rooms", "params": {"slip": 0.0}},
    )
    assert loaded.equals(library)
    for a, b in zip(loaded.options, library.options, strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert loaded.provenance == library.provenance and loaded.names == library.names
    # the JSON file itself loads too, and saving again gives the same bytes
    assert OptionLibrary.load(tmp_path / "lib" / JSON_NAME).equals(library)
    loaded.save(tmp_path / "again")
    for name in (JSON_NAME, NPZ_NAME):
        assert (tmp_path / "lib" / name).read_bytes() == (tmp_path / "again" / name).read_bytes()
    empty = OptionLibrary.empty(DOMAIN.num_states, 4)
    assert OptionLibrary.load(empty.save(tmp_path / "empty")).equals(empty)


def rewrite_npz(directory, **arrays):
    """Replace the arrays and re-sign both files, as a (buggy) foreign writer would."""
    with open(directory / NPZ_NAME, "wb") as f:
        np.savez(f, **arrays)
    resign(directory)


def resign(directory):
    from npbrs.skills.library import _checksum

    meta = json.loads((directory / JSON_NAME).read_text())
    meta["arrays"]["sha256"] = hashlib.sha256((directory / NPZ_NAME).read_bytes()).hexdigest()
    meta["checksum"] = _checksum(meta)
    (directory / JSON_NAME).write_text(json.dumps(meta))


@pytest.fixture
def saved(built, tmp_path):
    return built.library.save(tmp_path / "lib")


def arrays_of(library):
    return dict(
        zip(
            ("initiation", "policy", "termination"),
            (np.asarray(a) for a in library.options),
            strict=True,
        )
    )


def test_truncated_files_are_rejected(saved):
    data = (saved / NPZ_NAME).read_bytes()
    (saved / NPZ_NAME).write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="altered, truncated"):
        OptionLibrary.load(saved)
    resign(saved)  # even with a matching digest, half a zip archive is no library
    with pytest.raises(InputError, match="unreadable"):
        OptionLibrary.load(saved)
    text = (saved / JSON_NAME).read_text()
    (saved / JSON_NAME).write_text(text[: len(text) // 2])
    with pytest.raises(InputError, match="not valid JSON"):
        OptionLibrary.load(saved)


def test_altered_files_are_rejected(built, saved):
    arrays = arrays_of(built.library)
    arrays["termination"] = arrays["termination"].copy()
    arrays["termination"][0, 0] = 0.5
    with open(saved / NPZ_NAME, "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(InputError, match="SHA-256"):
        OptionLibrary.load(saved)
    built.library.save(saved)
    meta = json.loads((saved / JSON_NAME).read_text())
    meta["options"][0]["name"] = "edited"
    (saved / JSON_NAME).write_text(json.dumps(meta))
    with pytest.raises(InputError, match="checksum mismatch"):
        OptionLibrary.load(saved)


def test_foreign_files_are_rejected(built, saved, tmp_path):
    (saved / JSON_NAME).write_text(json.dumps({"format": "npbrs-demonstrations", "version": 1}))
    with pytest.raises(InputError, match="not an npbrs option library"):
        OptionLibrary.load(saved)
    (saved / JSON_NAME).write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe")
    with pytest.raises(InputError, match="not an npbrs option library"):
        OptionLibrary.load(saved)
    built.library.save(saved)
    rewrite_npz(saved, states=np.zeros((3, 4)))  # someone else's npz
    with pytest.raises(InputError, match="holds arrays"):
        OptionLibrary.load(saved)
    with open(saved / NPZ_NAME, "wb") as f:
        np.save(f, np.zeros(3))  # a plain .npy under the npz's name
    resign(saved)
    with pytest.raises(InputError, match="not an .npz"):
        OptionLibrary.load(saved)


class _Exploit:
    """Unpickling this would create ``marker``."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.mkdir, (str(self.marker),))


def test_loading_never_executes_code(built, saved, tmp_path):
    marker = tmp_path / "pwned"
    pickle.loads(pickle.dumps(_Exploit(marker)))  # the payload does work when unpickled ...
    assert marker.exists()
    marker.rmdir()
    arrays = arrays_of(built.library)
    arrays["termination"] = np.array([_Exploit(marker)], dtype=object)
    with open(saved / NPZ_NAME, "wb") as f:
        np.savez(f, **arrays)  # an object array: stored as a pickle inside the npz
    resign(saved)
    with pytest.raises(InputError, match="unreadable as plain arrays"):
        OptionLibrary.load(saved)
    assert not marker.exists()  # ... but loading a library never unpickles


def test_arrays_that_do_not_match_the_mdp_are_rejected(built, saved):
    with pytest.raises(InputError, match="cover 104 states, the MDP has 121"):
        OptionLibrary.load(saved, num_states=make_grid_world().num_states)
    with pytest.raises(InputError, match="choose among 4 actions, the MDP has 8"):
        OptionLibrary.load(saved, num_states=104, num_actions=8)
    with pytest.raises(InputError, match="built on"):
        OptionLibrary.load(saved, num_states=104, domain={"env": "code-game-world"})
    arrays = arrays_of(built.library)
    rewrite_npz(saved, **{k: v[:, :50] for k, v in arrays.items()})
    with pytest.raises(InputError, match="the JSON records"):
        OptionLibrary.load(saved)


def test_nan_or_out_of_range_beta_is_rejected(built, saved):
    arrays = arrays_of(built.library)
    arrays["termination"] = arrays["termination"].copy()
    arrays["termination"][0, 3] = np.nan
    with pytest.raises(InputError, match="finite"):
        OptionLibrary(Options(**arrays), built.library.provenance)
    rewrite_npz(saved, **arrays)
    with pytest.raises(InputError, match="must be finite"):
        OptionLibrary.load(saved)
    arrays["termination"][0, 3] = 1.5
    rewrite_npz(saved, **arrays)
    with pytest.raises(InputError, match=r"in \[0, 1\]"):
        OptionLibrary.load(saved)
    arrays["termination"][0, 3] = 1.0
    arrays["policy"] = arrays["policy"].copy()
    arrays["policy"][0, 0] = 7
    rewrite_npz(saved, **arrays)
    with pytest.raises(InputError, match="actions in"):
        OptionLibrary.load(saved)


def test_missing_files_and_unknown_schema_versions_are_rejected(saved, tmp_path):
    with pytest.raises(InputError, match="library.json missing"):
        OptionLibrary.load(tmp_path / "nowhere")
    meta = json.loads((saved / JSON_NAME).read_text())
    from npbrs.skills.library import _checksum

    meta["schema_version"] = 2
    meta["checksum"] = _checksum(meta)
    (saved / JSON_NAME).write_text(json.dumps(meta))
    with pytest.raises(InputError, match="unknown schema_version 2"):
        OptionLibrary.load(saved)
    meta["schema_version"] = 1
    meta["checksum"] = _checksum(meta)
    (saved / JSON_NAME).write_text(json.dumps(meta))
    (saved / NPZ_NAME).unlink()
    with pytest.raises(InputError, match="missing"):
        OptionLibrary.load(saved)


def test_library_views_and_checks(built):
    library = built.library
    assert len(library) == 2 and library.num_states == DOMAIN.num_states
    first = library.select([1])
    assert first.names == [library.names[1]]
    with pytest.raises(InputError, match="indices"):
        library.select([5])
    with pytest.raises(InputError, match="provenance records"):
        OptionLibrary(library.options, ())
    assert initiation_starts(library.options).shape == (2, 1, DOMAIN.num_states)


def test_svm_inputs_are_cells_in_grid_units_with_flags_set_apart():
    from npbrs.envs import make_code_game_world
    from npbrs.skills import describe_inputs, svm_inputs

    np.testing.assert_array_equal(INPUTS, DOMAIN.state_table)  # (row, col), one unit a cell
    game = make_code_game_world()
    inputs = svm_inputs(game)
    assert inputs.shape == (game.num_states, 9)
    np.testing.assert_array_equal(inputs[:, :2], game.state_table[:, :2])
    np.testing.assert_array_equal(inputs[:, 2:], 3.0 * game.state_table[:, 2:])
    assert describe_inputs(game)["flag_scale"] == 3.0
    with pytest.raises(InputError, match="flag_scale"):
        svm_inputs(game, flag_scale=0.0)


def test_the_library_figure_is_returned_when_no_path_is_given(built, tmp_path):
    fig = plot_library(built.library, DOMAIN)
    drawn = [ax for ax in fig.axes if ax.axison]
    assert len(drawn) == built.library.num_options
    matplotlib.pyplot.close(fig)
    path = plot_library(built.library, DOMAIN, tmp_path / "library.png")
    assert path == tmp_path / "library.png" and path.stat().st_size > 5_000
