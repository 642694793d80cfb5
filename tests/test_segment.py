"""segment(): the chosen state, InferenceData, save/load, iterative mode, Hamming distance."""

import json
import logging

import jax
import matplotlib.pyplot
import numpy as np
import pytest

from interrupt import InterruptAt
from npbrs.bphmm.segment import (
    RunSettings,
    SegmentationResult,
    SegmentProblem,
    hamming_distance,
    segment,
)
from npbrs.bphmm.state import NPBRSConfig
from npbrs.bphmm.synthetic import goal_rewards, synthetic_demonstrations
from npbrs.diagnostics import plot_traces
from npbrs.envs import free_running_mdp, make_four_rooms
from npbrs.errors import InputError

DOMAIN = make_four_rooms()
MDP = free_running_mdp(DOMAIN)
GOALS = {
    name: DOMAIN.encode(cell) for name, cell in {"A": (1, 1), "B": (11, 11), "C": (1, 11)}.items()
}


def demos(skills, seed, n=6, length=48):
    rewards = goal_rewards(DOMAIN.num_states, [GOALS[s] for s in skills], 5.0)
    return synthetic_demonstrations(jax.random.key(seed), MDP, rewards, n, length, 0.03)


def test_hamming_distance_aligns_labels():
    truth = np.array([[0, 0, 1, 1, 2, 2]])
    relabelled = np.array([[5, 5, 3, 3, 4, 4]])
    assert hamming_distance(relabelled, truth, [6]) == 0.0
    assert hamming_distance(np.array([[5, 5, 3, 3, 3, 3]]), truth, [6]) == pytest.approx(2 / 6)
    assert hamming_distance(relabelled, truth, [4]) == 0.0  # padding ignored


class _Records(logging.Handler):
    def __init__(self):
        super().__init__()
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


@pytest.fixture(scope="module")
def first_run():
    """Two skills with K_max = 2 slots: births find every slot in use, so K_max grows (to
    its limit 4 at once: each growth compiles the sweep again)."""
    data = demos("AB", seed=1)
    records = _Records()
    logging.getLogger("npbrs").addHandler(records)
    try:
        problem = SegmentProblem(
            data.trajectories,
            MDP,
            DOMAIN.features,
            reference_modes=data.true_modes,
            domain={"env": "four-rooms"},
        )
        result = segment(
            problem,
            NPBRSConfig(max_skills=2),
            RunSettings(num_chains=2, num_samples=40, num_warmup=40, seed=0, max_skills_limit=4),
        )
    finally:
        logging.getLogger("npbrs").removeHandler(records)
    return data, result, records.messages


def test_k_max_grows_by_a_logged_re_pad_during_warmup(first_run):
    _, result, messages = first_run
    history = result.run["max_skills_history"]
    assert history[0] == 2 and len(history) >= 2
    assert all(b > a for a, b in zip(history, history[1:], strict=False))
    assert result.config.max_skills == history[-1] == result.features.shape[1]
    assert result.reward_weights.shape[0] == history[-1]
    assert len(messages) == len(history) - 1 and "K_max = 2" in messages[0]


def test_segment_returns_a_consistent_chosen_state(first_run):
    data, result, _ = first_run
    n, t = data.true_modes.shape
    assert result.modes.shape == (n, t)
    assert result.features.shape == (n, result.config.max_skills)
    used = result.features[np.arange(n)[:, None], np.clip(result.modes, 0, None)]
    assert used.all()  # every mode lies in its trajectory's feature row
    assert result.num_skills == len(result.active_skills) >= 1
    assert result.draws["log_joint"].shape == (2, 40)
    assert np.isfinite(result.log_joint)
    assert result.log_joint >= result.draws["log_joint"].max() - 1e-3  # the best draw
    segments = result.segments(0)
    assert segments[0][1] == 0 and segments[-1][2] == int(result.lengths[0])
    # two goal-directed skills in 6 x 48 steps: the chosen segmentation is close to the truth
    assert result.hamming() < 0.25


def test_inference_data_has_label_invariant_quantities(first_run):
    _, result, _ = first_run
    idata = result.to_inference_data()
    for name in (
        "log_joint",
        "num_skills",
        "skills_per_trajectory",
        "segments_per_trajectory",
        "hamming",
    ):
        assert name in idata.posterior
    assert idata.posterior["log_joint"].shape == (2, 40)
    for move in ("flip", "birth", "death", "modes", "rewards"):
        assert f"accept_rate_{move}" in idata.sample_stats
    rates = result.acceptance_rates()
    assert rates["modes"] == 1.0 and 0.0 <= rates["flip"] <= 1.0
    # the per-trajectory log-likelihood, the demonstrations and the segmentation posterior
    assert idata.log_likelihood["actions"].dims == ("chain", "draw", "trajectory")
    assert idata.log_likelihood["actions"].shape == (2, 40, 6)
    assert np.all(idata.log_likelihood["actions"].values < 0)
    np.testing.assert_array_equal(idata.observed_data["actions"], result.actions)
    assert idata.segmentation["switch_probability"].shape == (6, 47)
    assert idata.segmentation["cosegmentation"].shape == (6, 48, 48)


def test_segmentation_posterior_of_a_run(first_run):
    data, result, _ = first_run
    p, c = result.switch_probabilities, result.cosegmentation
    assert p.shape == (6, 47) and np.all((p >= 0) & (p <= 1))
    np.testing.assert_array_equal(result.cosegmentation_rows, np.arange(6))
    np.testing.assert_allclose(np.diagonal(c, axis1=1, axis2=2), 1.0)
    np.testing.assert_allclose(c, np.swapaxes(c, 1, 2))
    np.testing.assert_allclose(np.diagonal(c, 1, axis1=1, axis2=2), 1 - p, atol=1e-6)
    for i in range(6):  # the chosen state's switches carry their posterior probability
        for switch in result.switches(i):
            assert switch["probability"] == pytest.approx(p[i, switch["step"]])
    # the true switches are far likelier switch points than the other steps
    truth = np.diff(np.asarray(data.true_modes), axis=1) != 0
    assert p[truth].mean() > 0.5 > 0.1 > p[~truth].mean()


def test_save_load_round_trip_and_rejects_bad_files(first_run, tmp_path):
    _, result, _ = first_run
    result.save(tmp_path / "run")
    loaded = SegmentationResult.load(tmp_path / "run")
    for name in (
        "features",
        "modes",
        "reward_weights",
        "lengths",
        "proposed",
        "accepted",
        "states",
        "actions",
        "switch_probabilities",
        "cosegmentation",
    ):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(result, name))
    assert loaded.config == result.config and loaded.log_joint == result.log_joint
    np.testing.assert_array_equal(loaded.draws["log_joint"], result.draws["log_joint"])
    assert (tmp_path / "run" / "posterior.nc").is_file()

    meta = json.loads((tmp_path / "run" / "state.json").read_text())
    meta["schema_version"] = 99
    (tmp_path / "run" / "state.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="schema_version"):
        SegmentationResult.load(tmp_path / "run")
    (tmp_path / "run" / "state.json").write_text("{not json")
    with pytest.raises(InputError, match="JSON"):
        SegmentationResult.load(tmp_path / "run")
    with pytest.raises(InputError, match="missing"):
        SegmentationResult.load(tmp_path / "nothing-here")


# slow (about 80 s): the default run covers iterative mode through `npbrs segment --previous`
# (test_env_names, test_loaders)
@pytest.mark.slow
def test_iterative_mode_freezes_old_segments_and_reuses_their_labels(first_run):
    first_data, first, _ = first_run
    second_data = demos("AC", seed=2)
    problem = SegmentProblem(
        second_data.trajectories,
        MDP,
        DOMAIN.features,
        domain={"env": "four-rooms"},
        previous_trajectories=first_data.trajectories,
    )
    second = segment(
        problem,
        run=RunSettings(
            num_chains=2,
            num_samples=40,
            num_warmup=40,
            seed=0,
            max_skills_limit=first.config.max_skills,
        ),
        previous=first,
    )  # one compilation less
    n1 = first.modes.shape[0]
    np.testing.assert_array_equal(second.modes[:n1], first.modes)
    np.testing.assert_array_equal(second.features[:n1], first.features)
    assert second.frozen[:n1].all() and not second.frozen[n1:].any()

    # The label the first run gave skill A (truth 0 in the first data) ...
    truth_first = np.asarray(first_data.true_modes)
    label_a = np.bincount(first.modes[truth_first == 0]).argmax()
    # ... is the label of skill A (truth 0 in the second data) in the second run.
    truth_second = np.asarray(second_data.true_modes)
    new_modes = second.modes[n1:, : truth_second.shape[1]]
    assert np.bincount(new_modes[truth_second == 0]).argmax() == label_a


def test_segment_rejects_bad_input(first_run):
    data, first, _ = first_run
    problem = SegmentProblem(data.trajectories, MDP, DOMAIN.features)
    again = SegmentProblem(
        data.trajectories, MDP, DOMAIN.features, previous_trajectories=data.trajectories
    )
    with pytest.raises(InputError, match="num_chains"):
        RunSettings(num_chains=0)
    with pytest.raises(InputError, match="previous_trajectories"):
        segment(problem, previous=first)
    with pytest.raises(InputError, match="made on"):
        segment(
            SegmentProblem(
                data.trajectories,
                MDP,
                DOMAIN.features,
                domain={"env": "grid-world"},
                previous_trajectories=data.trajectories,
            ),
            previous=first,
        )
    with pytest.raises(InputError, match="reference_modes"):
        SegmentProblem(data.trajectories, MDP, DOMAIN.features, reference_modes=np.zeros((1, 1)))
    with pytest.raises(InputError, match="start must be one of global, per-trajectory"):
        RunSettings(start="random")
    with pytest.raises(
        InputError,
        match=r"needs max_skills \(K_max\) >= the number of "
        r"trajectories \(6\), got 4",
    ):
        segment(problem, NPBRSConfig(max_skills=4), RunSettings(start="per-trajectory"))
    with pytest.raises(InputError, match="is for a first run"):
        segment(again, run=RunSettings(start="per-trajectory"), previous=first)


def test_a_start_with_a_skill_per_trajectory():
    """Every real row on its own slot, rewarded by the MaxEnt-IRL fit to it alone (the fit
    of row i is the one a separate fit of row i gives); padding rows get nothing."""
    from npbrs.bphmm.data import initial_state, own_skills, pad_data, prepare_data

    config = NPBRSConfig(max_skills=8)
    trajectories = demos("AB", seed=4, n=5).trajectories
    data = pad_data(
        prepare_data(jax.random.key(0), trajectories, MDP, DOMAIN.features, config),
        7,
        int(trajectories.max_length),
    )
    start = own_skills(jax.random.key(1), data, config)
    np.testing.assert_array_equal(
        start["features"], np.eye(7, 8, dtype=bool) & (np.arange(7) < 5)[:, None]
    )
    state = initial_state(jax.random.key(2), data, config, **start)
    lengths = np.asarray(trajectories.lengths)
    modes = np.asarray(state.modes)
    for i in range(5):
        assert (modes[i, : lengths[i]] == i).all() and (modes[i, lengths[i] :] == -1).all()
        row = type(trajectories)(*(x[i : i + 1] for x in trajectories))
        alone = prepare_data(jax.random.key(0), row, MDP, DOMAIN.features, config)
        np.testing.assert_allclose(start["reward_weights"][i], alone.global_weights, atol=1e-4)
    assert (modes[5:] == -1).all()
    with pytest.raises(InputError, match="max_skills >= 5, got 4"):
        own_skills(jax.random.key(1), data, NPBRSConfig(max_skills=4))


def test_ctrl_c_keeps_the_draws_so_far_or_raises_before_any(first_run, monkeypatch):
    data, first, _ = first_run
    config = first.config  # compiled already by the fixture
    # The fixture's settings (reference included), so the compiled sweeps are reused.
    problem = SegmentProblem(
        data.trajectories, MDP, DOMAIN.features, reference_modes=data.true_modes
    )
    run = RunSettings(
        num_chains=2,
        num_samples=75,
        num_warmup=25,
        seed=3,
        progress_bar=True,
        max_skills_limit=config.max_skills,
    )
    # Update 1 ends the warmup block, update 2 the first block of 25 draws.
    monkeypatch.setattr("npbrs.bphmm.run._progress_bar", lambda total: InterruptAt(2))
    result = segment(problem, config, run)
    assert result.run["interrupted"] and result.run["num_samples"] == 25
    assert result.draws["log_joint"].shape == (2, 25)
    assert result.proposed.shape[:2] == (2, 25) and np.isfinite(result.log_joint)

    monkeypatch.setattr("npbrs.bphmm.run._progress_bar", lambda total: InterruptAt(1))
    with pytest.raises(KeyboardInterrupt):
        segment(problem, config, run)


@pytest.mark.parametrize("pool_size", [64, 4])  # per-trajectory windows; one shared pool
def test_birth_pool_comes_from_the_trajectories_that_can_propose(pool_size):
    """In iterative mode only the new (non-frozen) trajectories propose births, so the
    data-driven pool is fitted to their windows: with the old ones frozen it equals the
    pool of the new ones alone (same key), whatever the old ones hold."""
    from npbrs.bphmm.data import prepare_data
    from npbrs.rl.trajectories import concatenate_trajectories

    config = NPBRSConfig(max_skills=4, data_pool_size=pool_size)
    old, new = demos("A", seed=1, n=5).trajectories, demos("BC", seed=2, n=3).trajectories
    both = concatenate_trajectories([old, new])
    frozen = np.arange(8) < 5
    key = jax.random.key(7)
    features = DOMAIN.features
    alone = prepare_data(key, new, MDP, features, config)
    iterative = prepare_data(key, both, MDP, features, config, frozen=frozen)
    np.testing.assert_array_equal(iterative.birth_pool, alone.birth_pool)
    np.testing.assert_array_equal(np.asarray(iterative.birth_sets)[5:], alone.birth_sets)


def test_the_trace_figure_is_returned_when_no_path_is_given(first_run, tmp_path):
    idata = first_run[1].to_inference_data()
    fig = plot_traces(idata)
    assert len(fig.axes) == 4  # log joint and K+: a density and a trace each
    matplotlib.pyplot.close(fig)
    assert plot_traces(idata, tmp_path / "t.png").stat().st_size > 5_000


def test_run_until_converged_on_padded_data(first_run):
    """Run-until-converged stops at the first block whose last half passes, or at the cap;
    padding (as a curriculum pads every task) leaves no trace in the result."""
    from npbrs.bphmm.convergence import convergence

    data, first, _ = first_run
    n, t = data.true_modes.shape
    problem = SegmentProblem(data.trajectories, MDP, DOMAIN.features)
    result = segment(
        problem,
        first.config,
        RunSettings(
            num_chains=2,
            num_samples=10,
            num_warmup=10,
            seed=4,
            block_size=10,
            until_rhat=1.5,
            max_sweeps=120,
            min_ess=10,
            padded_shape=(n + 3, t + 5),
            max_skills_limit=first.config.max_skills,
        ),
    )
    run = result.run
    assert result.modes.shape == (n, t) and result.features.shape[0] == n
    assert result.draws["skills_per_trajectory"].shape == (2, run["num_samples"], n)
    assert run["padded_shape"] == [n + 3, t + 5]
    done = run["num_warmup"] + run["num_samples"]
    assert done <= 120 and run["num_warmup"] == max(10, done // 2)
    numbers = convergence(result.draws)
    for name, value in numbers.items():
        assert run[name] == pytest.approx(value)
    assert run["converged"] == numbers.passes(1.5, 10)
    if not run["converged"]:
        assert done == 120  # only the cap stops an unconverged run
    assert 0 <= run["chosen"]["chain"] < 2 and 10 < run["chosen"]["sweep"] <= done
    with pytest.raises(InputError, match="until_rhat"):
        RunSettings(until_rhat=0.9, max_sweeps=100)
    with pytest.raises(InputError, match="padded_shape"):
        segment(problem, run=RunSettings(padded_shape=(n - 1, t)))
