"""Settings of the curriculum pipeline (Algorithm 4): one frozen, validated dataclass.

`CurriculumConfig` holds everything a run depends on -- the curriculum, the learning
protocol of the arms, the demonstrations, NPBRS, the options and the metrics -- and is
recorded in every result and checkpoint (a ``--resume`` with another config is refused).
`PRESETS` gives the two named scales: ``quick`` (small settings) and ``paper``
(the dissertation's: 1000 demonstrations per task, 10 seeds).

Tasks are named by strings, resolved on the domain by `resolve_task`:

- ``"task N"`` (or ``"N"``): task N of the code-game-world curriculum of Appendix C.1
  (`npbrs.envs.CURRICULUM`);
- ``"START->GOAL"``: a navigation task of one's own, each end a corner
  (``bottom-right``), a hallway (``right-hallway``) or a cell ``"row,col"``; on
  code-game-world both sets are outside any game with no password typed and any
  ``done`` flags, like tasks 1-4.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from npbrs.curriculum.metrics import MetricsConfig
from npbrs.envs import CURRICULUM, DOMAINS, StateSet, Task, curriculum_task, make_domain
from npbrs.envs.codegame import check_password
from npbrs.envs.tabular import Domain
from npbrs.errors import InputError
from npbrs.limits import MAX_SEEDS, MAX_STEPS, SEED_MAX
from npbrs.overrides import apply_overrides
from npbrs.rl import LearnerConfig
from npbrs.runner import DemonstrationSettings, NPBRSRun
from npbrs.settings import Validated, declared_fields, from_json, setting
from npbrs.skills import OptionsConfig

__all__ = [
    "CurriculumConfig",
    "MetricsConfig",
    "DemonstrationSettings",
    "CURRICULUM_LEARNER",
    "PRESETS",
    "DEFAULT_TASKS",
    "BOUNDS",
    "preset",
    "resolve_task",
    "config_differences",
]

#: The code-game-world curriculum of Appendix C.1, in order.
DEFAULT_TASKS = tuple(task.name for task in CURRICULUM.values())


#: The learners of a curriculum (`LearnerConfig`'s other defaults: gamma 0.9, epsilon 0.1,
#: options of at most 100 steps, the SMDP learner).
CURRICULUM_LEARNER = LearnerConfig(learning_rate=0.5, episodes=1500, q_init=-9.9)
#: Episodes of every learning arm at least: an area under a curve needs two.
MIN_EPISODES = 2


@dataclass(frozen=True)
class CurriculumConfig(Validated):
    """Settings of one curriculum run (defaults: the ``quick`` preset's protocol).

    Every field is checked here, before any work (`npbrs.settings`): a count is an integer
    within its `BOUNDS` -- `npbrs.limits`', tighter where a curriculum multiplies them (it
    keeps every task's demonstrations, per chain and draw). With the other fields at the
    presets', a run stays within the memory of a 24 GB machine; nothing is run or written
    outside them. Settings of a kind are blocks (dotted keys on the command line:
    ``learner.discount``, ``npbrs.chains``, ...); `from_json` rebuilds a config from its JSON
    form in results.json and the checkpoints.

    Attributes:
        tasks: the curriculum, task names in order (see the module docstring); the last
            one is the target task of ``task8_reduction`` and the sensitivity table.
        env: the domain (``code-game-world``; ``four-rooms``/``grid-world`` for
            navigation-only curricula).
        password: the code-game password, a permutation of ABC (code-game-world only).
        seed: the root seed. Every phase's random stream is derived from (seed, task
            index, phase name), so a resumed run draws exactly what an uninterrupted one
            would.
        seeds: learner seeds per arm (10 in the dissertation).
        max_steps: the episode cap.
        learner: every learning arm's `LearnerConfig`: ``episodes`` on every task (at least
            2), gamma, alpha, epsilon (the dissertation's 4.5 settings 0.9, 0.5, 0.1),
            ``max_option_steps``, and
            ``q_init``: default -9.9 = -0.99 / (1 - gamma): just optimistic (an untried
            action looks like reaching the goal in about 44 steps), the setting under which
            Q-learning, the baseline, learns fastest of those measured (task 8: 374k samples
            to threshold, against 521k under the dissertation's 0, which is optimistic by a
            whole step reward and makes every learner try every primitive action everywhere
            first; docs/decisions.md). Set it together with ``learner.discount``.
            ``learner``: the update rule of the option arms, ``"smdp"`` (the dissertation's,
            the default) or ``"intra-option"``; Q-learning has no options, where both are
            the same. The sensitivity table reports both under each ``q_init`` of its grid.
        demonstrations: the teacher and its demonstrations of every task
            (`npbrs.runner.DemonstrationSettings`; 1000 demonstrations in the dissertation).
        npbrs: the NPBRS run of every task (`npbrs.runner.NPBRSRun`).
        options: how skills become options (`npbrs.skills.OptionsConfig`); here with
            ``initiation_reach`` = 0.9 by default, so an option can be called wherever it
            reaches its termination region 9 times in 10, not only on the start cells of
            the demonstrations it came from (every curriculum task starts in one cell).
            A bare ``OptionsConfig(...)`` has it off: change one setting with
            ``dataclasses.replace(CurriculumConfig().options, nu=0.2)``.
        metrics: the transfer metrics (`npbrs.curriculum.metrics.MetricsConfig`).
        sensitivity: also run the last task's learners under q_init in {the default, 0 (the
            dissertation's), -1/(1-gamma) (pessimistic)} x learner in {smdp, intra-option}
            with the final library.
    """

    tasks: tuple[str, ...] = DEFAULT_TASKS
    env: str = setting("code-game-world", choices=DOMAINS)
    password: str = "ABC"
    seed: int = setting(0, low=0, high=SEED_MAX)
    seeds: int = setting(3, low=1, high=MAX_SEEDS)  # curves, Q-tables, resamples grow with it
    max_steps: int = setting(1000, low=1, high=MAX_STEPS)  # rollouts are 2 x demos of these
    learner: LearnerConfig = CURRICULUM_LEARNER
    demonstrations: DemonstrationSettings = field(default_factory=DemonstrationSettings)
    npbrs: NPBRSRun = field(default_factory=NPBRSRun)
    options: OptionsConfig = field(default_factory=lambda: OptionsConfig(initiation_reach=0.9))
    metrics: MetricsConfig = field(default_factory=MetricsConfig)
    sensitivity: bool = setting(True)

    def __post_init__(self):
        tasks = self.tasks
        if isinstance(tasks, str) or not hasattr(tasks, "__iter__"):
            raise InputError(f"tasks must be a sequence of task names, got {tasks!r}")
        tasks = tuple(str(t).strip() for t in tasks)
        if not tasks or any(not t for t in tasks):
            raise InputError("tasks must name at least one task, and no empty name")
        object.__setattr__(self, "tasks", tasks)
        object.__setattr__(self, "password", check_password(self.password))
        super().__post_init__()

    def check(self) -> None:
        episodes = self.learner.episodes
        if episodes < MIN_EPISODES:
            raise InputError(
                f"learner.episodes must be at least {MIN_EPISODES} in a curriculum "
                f"(an area under a learning curve), got {episodes}"
            )
        self.metrics.check_episodes(episodes)

    @classmethod
    def from_json(cls, data: dict) -> CurriculumConfig:
        """The config of its JSON form (``results.json``'s and the checkpoints' ``config``);
        an `InputError` names the keys of another layout (an older npbrs's flat one)."""
        return from_json(cls, data)

    def arm_learner(
        self,
        *,
        q_init: float | None = None,
        learner: str | None = None,
        episodes: int | None = None,
    ) -> LearnerConfig:
        """The `LearnerConfig` of an arm (overrides for the sensitivity cells, the teacher)."""
        changes = {"q_init": q_init, "learner": learner, "episodes": episodes}
        return dataclasses.replace(
            self.learner, **{k: v for k, v in changes.items() if v is not None}
        )

    def make_domain(self) -> Domain:
        """The run's domain (code-game-world with the run's password)."""
        params = {"password": self.password} if self.env == "code-game-world" else {}
        return make_domain(self.env, **params)

    @property
    def pessimistic_q_init(self) -> float:
        """-1 / (1 - gamma): the value of never reaching the goal under -1 step rewards."""
        return round(-1.0 / (1.0 - float(self.learner.discount)), 10)

    def replace(self, **changes: object) -> CurriculumConfig:
        """This config with some fields changed: top-level ones, or dotted keys of a block
        (``replace(**{"npbrs.chains": 2})``)."""
        return apply_overrides(self, changes, "")


#: (smallest, largest) of every count of `CurriculumConfig`, by dotted key (the command
#: line's help).
BOUNDS: dict[str, tuple[int, int]] = {
    key: (field.metadata["low"], field.metadata["high"])
    for key, field in declared_fields(CurriculumConfig).items()
    if field.metadata.get("high") is not None and field.type in ("int", "int | None")
}


#: The named scales (dotted keys). ``quick``: all eight tasks, 10 demonstrations per task,
#: 3 seeds. ``paper``: the dissertation's 1000 demonstrations per task and 10 seeds per
#: arm. Both run NPBRS on every task with 4 chains until R-hat <= 1.05 and ESS >= 100 (the
#: defaults above).
PRESETS: dict[str, dict] = {
    "quick": {},
    "paper": {"seeds": 10, "demonstrations.demos": 1000},
}


def preset(name: str, **overrides: object) -> CurriculumConfig:
    """The config of a named preset with some fields overridden (top-level fields, whole
    blocks, or dotted keys: ``preset("quick", **{"learner.episodes": 30})``)."""
    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r}; valid: {', '.join(PRESETS)}")
    return CurriculumConfig().replace(**PRESETS[name]).replace(**overrides)


def _position(text: str, where: str):
    text = text.strip()
    if "," in text:
        try:
            row, col = (int(v) for v in text.split(","))
        except ValueError:
            raise InputError(
                f"{where}: a cell is 'row,col' with two integers, got {text!r}"
            ) from None
        return (row, col)
    return text


def resolve_task(domain: Domain, name: str, max_steps: int) -> Task:
    """The `Task` a curriculum entry names on ``domain`` (see the module docstring)."""
    spec = str(name).strip()
    number = spec[5:].strip() if spec.lower().startswith("task ") else spec
    if number.isdigit():
        if domain.name != "code-game-world":
            raise InputError(
                f"task {spec!r}: the numbered tasks are code-game-world's; on "
                f"{domain.name} name a task 'START->GOAL'"
            )
        if int(number) not in CURRICULUM:
            raise InputError(
                f"undefined task {spec!r}; the curriculum has tasks "
                f"{min(CURRICULUM)}-{max(CURRICULUM)}, or name one "
                "'START->GOAL' (corners, hallways or 'row,col' cells)"
            )
        return dataclasses.replace(curriculum_task(int(number)), max_steps=max_steps)
    if "->" not in spec:
        raise InputError(
            f"undefined task {spec!r}: name a curriculum task 'task N' "
            f"({min(CURRICULUM)}-{max(CURRICULUM)}, code-game-world) or a "
            "navigation task 'START->GOAL' (e.g. 'bottom-right->top-left')"
        )
    start_text, goal_text = spec.split("->", 1)
    flags = (0, 0, 0, 0) if domain.name == "code-game-world" else ()
    start = StateSet(_position(start_text, f"task {spec!r}"), flags)
    goal = StateSet(_position(goal_text, f"task {spec!r}"), flags)
    try:
        start.mask(domain), goal.mask(domain)
    except InputError as err:
        raise InputError(f"task {spec!r}: {err}") from None
    return Task(
        spec,
        start,
        goal,
        f"navigate from {start_text.strip()} to {goal_text.strip()}",
        max_steps=max_steps,
    )


def config_differences(stored: dict, current: dict, prefix: str = "") -> list[str]:
    """Fields where two JSON forms of a config differ, as ``"name: stored -> current"``."""
    out = []
    for key in sorted(set(stored) | set(current)):
        a, b = stored.get(key, "<absent>"), current.get(key, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}: {a!r} -> {b!r}")
    return out
