"""Learning arms over seeds, and demonstrations of a learned task: what every experiment runs.

An *arm* is an option library (``None``: primitives only) and the `LearnerConfig` that
learns with it. `learn_arms` gives each arm's learning curves over its seeds; serially
(the default) one `train_seeds` call per arm in turn, on a parallel executor
(`npbrs.executors`) every arm's seeds in chunks at once. `train_seeds` gives a seed the
same curve in any batch (each seed's learner is a vmapped, independent computation), so
the curves do not depend on the executor nor on the number of workers.

The optional ``phases`` hooks keep a caller's own bookkeeping around each arm: a
curriculum checkpoints every arm as a phase and skips the finished ones on a resume.

    curves = learn_arms({"primitives": Arm(None, learner),
                         "options": Arm(library.options, learner)}, mdp, seeds)

`grid_arms` makes the arms of a q_init x learner grid (the curriculum's sensitivity table,
`npbrs protocol`).

`teach` and `demonstrate` are the teacher of the curriculum and of `npbrs discover`: a
task learned with Q-learning, then its greedy policy rolled out, Q-values equal to some
decimals counting as ties broken at random (so the demonstrations show every move that
is optimal, as Q-learning brings equally good actions to equal values only up to its
last updates); `DemonstrationSettings` is the block of a config that sets them.

`NPBRSRun` is the block of a config that sets an NPBRS run (`npbrs.bphmm.segment.segment`):
the curriculum's, `npbrs discover`'s and `npbrs taxi`'s, each with its own defaults.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.bphmm.convergence import ESS_MIN, check_convergence_settings
from npbrs.bphmm.run import ITERATIVE_STARTS, RunSettings
from npbrs.bphmm.state import NPBRSConfig
from npbrs.envs.features import FEATURE_MAPS
from npbrs.envs.tabular import TabularMDP
from npbrs.executors import Executor, SerialExecutor
from npbrs.limits import MAX_CHAINS, MAX_EPISODES, MAX_SKILLS
from npbrs.rl import LearnerConfig, LearningCurves, Options, rollout, train_seeds
from npbrs.rl.trajectories import Trajectories
from npbrs.settings import Validated, setting
from npbrs.signals import raise_if_interrupted

__all__ = [
    "Arm",
    "Curves",
    "Phases",
    "GridCell",
    "grid_arms",
    "learn_arms",
    "seed_chunks",
    "train_chunk",
    "jumpstart_summary",
    "teach",
    "demonstrate",
    "Rollouts",
    "DemonstrationSettings",
    "NPBRSRun",
    "Stages",
]


class Arm(NamedTuple):
    """A learning arm: its options (``None``: primitives only) and its learner settings."""

    options: Options | None
    learner: LearnerConfig


class GridCell(NamedTuple):
    """An arm of a q_init x learner grid: its q_init, its library's name (``None``:
    Q-learning) and its learner (``"smdp"`` for Q-learning, where both are the same)."""

    q_init: float
    library: str | None
    learner: str


def grid_arms(
    libraries: Mapping[str, Options],
    base: LearnerConfig,
    q_inits: Sequence[float],
    learners: Sequence[str],
) -> dict[GridCell, Arm]:
    """Q-learning and every library under every learner at every q_init of a grid, the
    other settings ``base``'s: cell -> arm, by q_init, then Q-learning, then library x
    learner."""
    arms = {}
    for q_init in q_inits:
        arms[GridCell(q_init, None, "smdp")] = Arm(
            None, dataclasses.replace(base, q_init=float(q_init), learner="smdp")
        )
        for name, options in libraries.items():
            for learner in learners:
                arms[GridCell(q_init, name, learner)] = Arm(
                    options, dataclasses.replace(base, q_init=float(q_init), learner=learner)
                )
    return arms


class Curves(NamedTuple):
    """An arm's learning curves: ``steps`` and ``returns`` [seed, episode]."""

    steps: np.ndarray
    returns: np.ndarray


class Phases(Protocol):
    """Hooks around each arm (a curriculum's checkpoints).

    ``done(name)``: the arm is finished already (not computed in a batch);
    ``run(name, compute)``: the arm's curves, calling ``compute()`` -- which returns the
    curves and the seconds their jobs took (``None`` when computed in this call) -- if
    they are not at hand.
    """

    def done(self, name: str) -> bool: ...

    def run(self, name: str, compute: Callable[[], tuple[Curves, float | None]]) -> Curves: ...


class _Compute:
    """No bookkeeping: every arm computed now."""

    @staticmethod
    def done(name: str) -> bool:
        return False

    @staticmethod
    def run(name: str, compute) -> Curves:
        return compute()[0]


def seed_chunks(seeds: list[int], parts: int) -> list[list[int]]:
    """``seeds`` in ``parts`` contiguous chunks of near-equal size (none empty)."""
    parts = max(1, min(int(parts), len(seeds)))
    bounds = np.linspace(0, len(seeds), parts + 1).round().astype(int)
    return [list(seeds[a:b]) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def train_chunk(job: dict) -> dict:
    """One executor job: `train_seeds` on a chunk of an arm's seeds (plain data in and out).

    ``job``: ``mdp`` and ``options`` with NumPy leaves (``options`` may be None), the
    ``config`` (`LearnerConfig`) and the ``seeds``. Returns int32 ``steps`` and float32
    ``returns`` [seed, episode] as NumPy arrays, and the job's ``seconds``.
    """
    started = time.perf_counter()
    mdp = jax.tree.map(jnp.asarray, job["mdp"])
    options = None if job["options"] is None else jax.tree.map(jnp.asarray, job["options"])
    curves = train_seeds(job["seeds"], mdp, options, job["config"])
    return {
        "steps": np.asarray(curves.steps, np.int32),
        "returns": np.asarray(curves.returns, np.float32),
        "seconds": time.perf_counter() - started,
    }


def learn_arms(
    arms: Mapping[str, Arm],
    mdp: TabularMDP,
    seeds: Sequence[int] | Mapping[str, Sequence[int]],
    executor: Executor | None = None,
    *,
    phases: Phases | None = None,
    say: Callable[[str], None] | None = None,
) -> dict[str, Curves]:
    """Every arm's curves on ``mdp``, by name (in the order of ``arms``).

    ``seeds``: the learner seeds of every arm, or per arm name. Serially each arm runs one
    `train_seeds` call when its turn comes (inside ``phases.run``); on a parallel executor
    the seed chunks of the arms not ``phases.done`` run first, all at once (``say`` tells
    how many jobs).
    """
    phases = _Compute() if phases is None else phases
    executor = SerialExecutor() if executor is None else executor

    def seeds_of(name: str) -> list[int]:
        return list(seeds[name] if isinstance(seeds, Mapping) else seeds)

    computed = {}
    pending = [name for name in arms if not phases.done(name)]
    if pending and not isinstance(executor, SerialExecutor):
        raise_if_interrupted()  # a batch runs before its phases' own checks
        computed = _batch({name: arms[name] for name in pending}, mdp, seeds_of, executor, say)

    def compute(name: str):
        if name in computed:
            return computed[name]
        arm = arms[name]
        curves = train_seeds(seeds_of(name), mdp, arm.options, arm.learner)
        return Curves(np.asarray(curves.steps), np.asarray(curves.returns)), None

    return {name: phases.run(name, lambda name=name: compute(name)) for name in arms}


def _batch(
    arms: Mapping[str, Arm], mdp: TabularMDP, seeds_of, executor: Executor, say
) -> dict[str, tuple[Curves, float]]:
    """Every arm's seeds in chunks on the executor: name -> (curves, seconds of its jobs)."""
    plain_mdp = jax.tree.map(np.asarray, mdp)  # plain data for other processes
    # Enough chunks to give every worker a job; fewer, larger chunks otherwise (the
    # chunking changes no result, only how the work is shared).
    workers = executor.workers or sum(len(seeds_of(name)) for name in arms)  # no limit: all
    parts = -(-workers // len(arms))
    jobs, owners = [], []
    for name, arm in arms.items():
        options = None if arm.options is None else jax.tree.map(np.asarray, arm.options)
        for chunk in seed_chunks(seeds_of(name), parts):
            jobs.append(
                {"mdp": plain_mdp, "options": options, "config": arm.learner, "seeds": chunk}
            )
            owners.append(name)
    if say is not None:
        say(f"{', '.join(arms)}: {len(jobs)} jobs of seeds on {executor.describe()}")
    results = executor.map(train_chunk, jobs)
    computed = {}
    for name in arms:
        parts_of = [r for r, owner in zip(results, owners, strict=True) if owner == name]
        curves = Curves(
            np.concatenate([r["steps"] for r in parts_of]),
            np.concatenate([r["returns"] for r in parts_of]),
        )
        computed[name] = (curves, sum(r["seconds"] for r in parts_of))
    return computed


def jumpstart_summary(curves: Curves, first_episodes: int, num_options: int | None = None) -> dict:
    """An arm's mean steps over its first ``first_episodes`` episodes (the jumpstart) and
    its last 10, with its curves [seed][episode]."""
    steps = np.asarray(curves.steps)
    summary = {} if num_options is None else {"num_options": num_options}
    return {
        **summary,
        "first_episodes": int(first_episodes),
        "mean_steps_first_episodes": float(steps[:, :first_episodes].mean()),
        "mean_steps_last_10_episodes": float(steps[:, -10:].mean()),
        "steps_per_episode": steps.tolist(),
        "returns_per_episode": np.asarray(curves.returns).round(4).tolist(),
    }


@dataclass(frozen=True)
class DemonstrationSettings(Validated):
    """A teacher and its demonstrations (`teach`, `demonstrate`).

    Attributes:
        teacher_episodes: Q-learning episodes that learn a task before it is demonstrated.
        demos: demonstrations per task.
        demo_tie_decimals: Q-values equal to this many decimals are ties in the
            demonstrations (broken at random); ``None``: exact ties only.
    """

    teacher_episodes: int = setting(3000, low=1, high=MAX_EPISODES)
    # NPBRS keeps every task's demonstrations, per chain and draw
    demos: int = setting(10, low=1, high=5_000)
    demo_tie_decimals: int | None = setting(4, low=0, high=15)  # float64 has no more


@dataclass(frozen=True)
class NPBRSRun(Validated):
    """An NPBRS run (`npbrs.bphmm.segment.segment`), a block of an experiment's config:
    the curriculum's (every task, these defaults), `npbrs discover`'s and `npbrs taxi`'s
    (their own defaults). `model` and `settings` make a run's `NPBRSConfig` and
    `RunSettings` of it.

    Attributes:
        chains, warmup, samples, max_skills: vectorized chains, warmup and kept sweeps per
            chain, K_max.
        split_merge: split-or-merge proposals per NPBRS sweep (0: the move off;
            `npbrs.bphmm.moves.split_merge`).
        iterative_start: where an iterative run (a task after the first, whose
            predecessors' segments are kept) starts its new demonstrations (`segment`'s
            ``iterative_start``): ``"new-skill"`` (the known skills and one new skill
            fitted to them) or ``"known-skills"`` (the known skills only, as the
            dissertation initialises iterative NPBRS).
        until_rhat, max_sweeps: run-until-converged NPBRS: after the warmup, blocks of
            sweeps until R-hat(log joint) and R-hat(K+) are at most ``until_rhat`` (in
            (1, 2]) and both bulk ESS at least 100 on the last half of the sweeps (at least
            ``samples`` of them), or ``max_sweeps`` sweeps per chain; ``until_rhat=None``:
            exactly ``warmup + samples`` sweeps (``max_sweeps`` unused). Either way the
            R-hats and ESS are in results.json, and a run whose chains did not pass is
            flagged there.
        reward_features: the skills' reward features, one of
            `npbrs.envs.features.FEATURE_MAPS` (``"states"``: one-hot over states;
            ``"cells+flags"``: one-hot over cells plus the state's flags, so a skill's
            policy is defined under every flag setting; ``"cells"``: the position only).
    """

    chains: int = setting(4, low=1, high=MAX_CHAINS)
    warmup: int = setting(50, low=0, high=10_000)
    samples: int = setting(100, low=1, high=10_000)  # NPBRS keeps every sample's modes
    max_skills: int = setting(10, low=1, high=MAX_SKILLS)
    split_merge: int = setting(0, low=0, high=1000)
    iterative_start: str = setting("new-skill", choices=ITERATIVE_STARTS)
    until_rhat: float | None = setting(1.05, low=1.0, high=2.0, low_open=True)
    max_sweeps: int = setting(600, low=1, high=10_000)
    reward_features: str = setting("states", choices=FEATURE_MAPS)

    def check(self) -> None:
        check_convergence_settings(
            self.until_rhat,
            None if self.until_rhat is None else self.max_sweeps,
            ESS_MIN,
            self.warmup,
            self.samples,
            self.chains,
        )

    def model(self) -> NPBRSConfig:
        """The model settings of a first task's run (later tasks keep the previous one's)."""
        return NPBRSConfig(max_skills=self.max_skills, split_merge_per_sweep=self.split_merge)

    def settings(
        self, seed: int, padded_shape: tuple[int, int] | None = None, progress_bar: bool = False
    ) -> RunSettings:
        """The `RunSettings` of a task's run from ``seed``."""
        return RunSettings(
            num_chains=self.chains,
            num_samples=self.samples,
            num_warmup=self.warmup,
            seed=seed,
            progress_bar=progress_bar,
            until_rhat=self.until_rhat,
            max_sweeps=None if self.until_rhat is None else self.max_sweeps,
            padded_shape=padded_shape,
            iterative_start=self.iterative_start,
        )


def teach(mdp: TabularMDP, learner: LearnerConfig, seed: int) -> LearningCurves:
    """The teacher: Q-learning (no options) on ``mdp`` with one seed."""
    return train_seeds([seed], mdp, None, learner)


class Rollouts(NamedTuple):
    """A teacher's greedy rollouts and which reached the goal (bool[N])."""

    trajectories: Trajectories
    reached: np.ndarray

    def successful(self, count: int) -> Trajectories:
        """The first ``count`` rollouts that reach the goal, trimmed to their longest."""
        return self.trajectories.select(np.flatnonzero(self.reached)[:count])


def demonstrate(
    teacher: LearningCurves,
    mdp: TabularMDP,
    n: int,
    key: jax.Array,
    *,
    tie_decimals: int | None = None,
) -> Rollouts:
    """``n`` rollouts of the teacher's greedy policy on ``mdp`` from ``key``.

    Q-values equal to ``tie_decimals`` decimals are ties, broken at random (``None``:
    exact ties only). A rollout reached the goal if it took a step and ended terminal.
    """
    q_values = np.asarray(teacher.q_values[0])
    if tie_decimals is not None:
        q_values = np.round(q_values, int(tie_decimals))
    trajectories = rollout(key, mdp, q_values, n)
    lengths = np.asarray(trajectories.lengths)
    final = np.asarray(trajectories.states)[np.arange(lengths.size), lengths]
    return Rollouts(trajectories, np.asarray(mdp.terminal)[final] & (lengths > 0))


class Stages:
    """Wall seconds per stage of a run: ``lap(name)`` ends the stage begun at the last lap
    (or at construction); ``seconds`` maps the stages, in order, to their seconds."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self._since = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.seconds[stage] = round(now - self._since, 3)
        self._since = now
