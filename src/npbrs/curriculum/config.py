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

from npbrs.bphmm.convergence import ESS_MIN, check_convergence_settings
from npbrs.bphmm.segment import ITERATIVE_STARTS
from npbrs.envs import CURRICULUM, DOMAINS, StateSet, Task, curriculum_task, make_domain
from npbrs.envs.codegame import check_password
from npbrs.envs.features import FEATURE_MAPS
from npbrs.envs.tabular import Domain
from npbrs.errors import InputError
from npbrs.limits import (
    MAX_CHAINS,
    MAX_EPISODES,
    MAX_OPTION_STEPS,
    MAX_SEEDS,
    MAX_SKILLS,
    MAX_STEPS,
    SEED_MAX,
)
from npbrs.rl import LearnerConfig
from npbrs.rl.learning import LEARNERS
from npbrs.settings import Validated, setting
from npbrs.skills import OptionsConfig

__all__ = ["CurriculumConfig", "PRESETS", "DEFAULT_TASKS", "BOUNDS", "preset", "resolve_task",
           "config_differences"]

#: The code-game-world curriculum of Appendix C.1, in order.
DEFAULT_TASKS = tuple(task.name for task in CURRICULUM.values())


@dataclass(frozen=True)
class CurriculumConfig(Validated):
    """Settings of one curriculum run (defaults: the ``quick`` preset's protocol).

    Every field is checked here, before any work (`npbrs.settings`): a count is an integer
    within its `BOUNDS` -- `npbrs.limits`', tighter where a curriculum multiplies them (it
    keeps every task's demonstrations, per chain and draw). With the other fields at the
    presets', a run stays within the memory of a 24 GB machine; nothing is run or written
    outside them.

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
        episodes: episodes of every learning arm on every task.
        max_steps: the episode cap.
        discount, learning_rate, epsilon: the learners' gamma, alpha, epsilon (the
            dissertation's 4.5 settings 0.9, 0.5, 0.1).
        q_init: the initial Q-value of every learning arm. Default -9.9 = -0.99 / (1 - gamma):
            just optimistic (an untried action looks like reaching the goal in about 44
            steps), the setting under which Q-learning, the baseline, learns fastest of
            those measured (task 8: 374k samples to threshold, against 521k under the
            dissertation's 0, which is optimistic by a whole step reward and makes every
            learner try every primitive action everywhere first; docs/decisions.md). Set it
            together with ``discount``.
        learner: the update rule of the option arms, ``"smdp"`` (the dissertation's, the
            default) or ``"intra-option"``; Q-learning has no options, where both are the
            same. The sensitivity table reports both under each ``q_init`` of its grid.
        max_option_steps: an option runs at most this many primitive steps.
        teacher_episodes: Q-learning episodes that learn a task before it is demonstrated.
        demos: demonstrations per task (1000 in the dissertation).
        demo_tie_decimals: Q-values equal to this many decimals are ties in the
            demonstrations (broken at random); ``None``: exact ties only.
        chains, warmup, samples, max_skills: the NPBRS run of every task (vectorized
            chains, warmup and kept sweeps per chain, K_max).
        split_merge: split-or-merge proposals per NPBRS sweep (0: the move off;
            `npbrs.bphmm.moves.split_merge`).
        iterative_start: where each task after the first starts its new demonstrations
            (`npbrs.bphmm.segment.segment`'s ``iterative_start``): ``"new-skill"`` (the
            known skills and one new skill fitted to them) or ``"known-skills"`` (the
            known skills only, as the dissertation initialises iterative NPBRS).
        until_rhat, max_sweeps: run-until-converged NPBRS (`npbrs.bphmm.segment.segment`):
            after the warmup, blocks of sweeps until R-hat(log joint) and R-hat(K+) are at
            most ``until_rhat`` and both bulk ESS at least 100 on the last half of the
            sweeps (at least ``samples`` of them), or ``max_sweeps`` sweeps per chain;
            ``until_rhat=None``: exactly ``warmup + samples`` sweeps. Either way every
            task's R-hats and ESS are in results.json, and a task whose chains did not pass
            is flagged there and counted in the run's last line.
        options: how skills become options (`npbrs.skills.OptionsConfig`); here with
            ``initiation_reach`` = 0.9 by default, so an option can be called wherever it
            reaches its termination region 9 times in 10, not only on the start cells of
            the demonstrations it came from (every curriculum task starts in one cell).
            A bare ``OptionsConfig(...)`` has it off: change one setting with
            ``dataclasses.replace(CurriculumConfig().options, nu=0.2)``.
        threshold_factor: the time-to-threshold threshold is this times optimal steps.
        window: episodes in the smoothed episode length of time to threshold.
        first_episodes, last_episodes: episodes of jumpstart and asymptotic performance.
        num_resamples: bootstrap resamples of the 95% intervals.
        sensitivity: also run the last task's learners under q_init in {the default, 0 (the
            dissertation's), -1/(1-gamma) (pessimistic)} x learner in {smdp, intra-option}
            with the final library.
        reward_features: the skills' reward features, one of
            `npbrs.envs.features.FEATURE_MAPS` (``"states"``: one-hot over states;
            ``"cells+flags"``: one-hot over cells plus the state's flags, so a skill's
            policy is defined under every flag setting).
    """

    tasks: tuple[str, ...] = DEFAULT_TASKS
    env: str = setting("code-game-world", choices=DOMAINS)
    password: str = "ABC"
    seed: int = setting(0, low=0, high=SEED_MAX)
    seeds: int = setting(3, low=1, high=MAX_SEEDS)  # curves, Q-tables, resamples grow with it
    episodes: int = setting(1500, low=2, high=MAX_EPISODES)  # two at least: an area
    max_steps: int = setting(1000, low=1, high=MAX_STEPS)  # rollouts are 2 x demos of these
    discount: float = 0.9
    learning_rate: float = 0.5
    epsilon: float = 0.1
    q_init: float = -9.9
    learner: str = setting("smdp", choices=LEARNERS)
    max_option_steps: int = setting(100, low=1, high=MAX_OPTION_STEPS)
    teacher_episodes: int = setting(3000, low=1, high=MAX_EPISODES)
    # NPBRS keeps every task's demonstrations, per chain and draw
    demos: int = setting(10, low=1, high=5_000)
    demo_tie_decimals: int | None = setting(4, low=0, high=15)  # float64 has no more
    chains: int = setting(4, low=1, high=MAX_CHAINS)
    warmup: int = setting(50, low=0, high=10_000)
    samples: int = setting(100, low=1, high=10_000)  # NPBRS keeps every sample's modes
    max_skills: int = setting(10, low=1, high=MAX_SKILLS)
    split_merge: int = setting(0, low=0, high=1000)
    iterative_start: str = setting("new-skill", choices=ITERATIVE_STARTS)
    until_rhat: float | None = 1.05
    max_sweeps: int = setting(600, low=1, high=10_000)
    options: OptionsConfig = field(default_factory=lambda: OptionsConfig(initiation_reach=0.9))
    threshold_factor: float = setting(2.0, low=1.0)
    window: int = setting(5, low=1, high=MAX_EPISODES)
    first_episodes: int = setting(10, low=1, high=MAX_EPISODES)
    last_episodes: int = setting(10, low=1, high=MAX_EPISODES)
    num_resamples: int = setting(10_000, low=1, high=100_000)  # [resamples, seeds] arrays
    sensitivity: bool = setting(True)
    reward_features: str = setting("states", choices=FEATURE_MAPS)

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
        check_convergence_settings(self.until_rhat, None if self.until_rhat is None
                                   else self.max_sweeps, ESS_MIN, self.warmup, self.samples,
                                   self.chains)
        for name in ("window", "first_episodes", "last_episodes"):
            if getattr(self, name) > self.episodes:
                raise InputError(f"{name} ({getattr(self, name)}) cannot exceed episodes "
                                 f"({self.episodes})")
        self.learner_config()  # validates discount, learning_rate, epsilon, q_init

    def learner_config(self, *, q_init: float | None = None, learner: str | None = None,
                       episodes: int | None = None) -> LearnerConfig:
        """The `LearnerConfig` of an arm (overrides for the sensitivity cells, the teacher)."""
        return LearnerConfig(
            discount=float(self.discount), learning_rate=float(self.learning_rate),
            epsilon=float(self.epsilon),
            episodes=int(self.episodes if episodes is None else episodes),
            q_init=float(self.q_init if q_init is None else q_init),
            max_option_steps=int(self.max_option_steps),
            learner=self.learner if learner is None else learner,
        )

    def make_domain(self) -> Domain:
        """The run's domain (code-game-world with the run's password)."""
        params = {"password": self.password} if self.env == "code-game-world" else {}
        return make_domain(self.env, **params)

    @property
    def pessimistic_q_init(self) -> float:
        """-1 / (1 - gamma): the value of never reaching the goal under -1 step rewards."""
        return round(-1.0 / (1.0 - float(self.discount)), 10)

    def replace(self, **changes) -> CurriculumConfig:
        return dataclasses.replace(self, **changes)


#: (smallest, largest) of every count of `CurriculumConfig` (the command line's help).
BOUNDS: dict[str, tuple[int, int]] = {
    f.name: (f.metadata["low"], f.metadata["high"]) for f in dataclasses.fields(CurriculumConfig)
    if f.metadata.get("high") is not None and f.type in ("int", "int | None")}


#: The named scales. ``quick``: all eight tasks, 10 demonstrations per task, 3 seeds.
#: ``paper``: the dissertation's 1000 demonstrations per task and 10 seeds per arm. Both
#: run NPBRS on every task with 4 chains until R-hat <= 1.05 and ESS >= 100 (the
#: defaults above).
PRESETS: dict[str, dict] = {
    "quick": {},
    "paper": {"seeds": 10, "demos": 1000},
}


def preset(name: str, **overrides) -> CurriculumConfig:
    """The config of a named preset with some fields overridden."""
    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r}; valid: {', '.join(PRESETS)}")
    return CurriculumConfig(**{**PRESETS[name], **overrides})


def _position(text: str, where: str):
    text = text.strip()
    if "," in text:
        try:
            row, col = (int(v) for v in text.split(","))
        except ValueError:
            raise InputError(f"{where}: a cell is 'row,col' with two integers, got "
                             f"{text!r}") from None
        return (row, col)
    return text


def resolve_task(domain: Domain, name: str, max_steps: int) -> Task:
    """The `Task` a curriculum entry names on ``domain`` (see the module docstring)."""
    spec = str(name).strip()
    number = spec[5:].strip() if spec.lower().startswith("task ") else spec
    if number.isdigit():
        if domain.name != "code-game-world":
            raise InputError(f"task {spec!r}: the numbered tasks are code-game-world's; on "
                             f"{domain.name} name a task 'START->GOAL'")
        if int(number) not in CURRICULUM:
            raise InputError(f"undefined task {spec!r}; the curriculum has tasks "
                             f"{min(CURRICULUM)}-{max(CURRICULUM)}, or name one "
                             "'START->GOAL' (corners, hallways or 'row,col' cells)")
        return dataclasses.replace(curriculum_task(int(number)), max_steps=max_steps)
    if "->" not in spec:
        raise InputError(f"undefined task {spec!r}: name a curriculum task 'task N' "
                         f"({min(CURRICULUM)}-{max(CURRICULUM)}, code-game-world) or a "
                         "navigation task 'START->GOAL' (e.g. 'bottom-right->top-left')")
    start_text, goal_text = spec.split("->", 1)
    flags = (0, 0, 0, 0) if domain.name == "code-game-world" else ()
    start = StateSet(_position(start_text, f"task {spec!r}"), flags)
    goal = StateSet(_position(goal_text, f"task {spec!r}"), flags)
    try:
        start.mask(domain), goal.mask(domain)
    except InputError as err:
        raise InputError(f"task {spec!r}: {err}") from None
    return Task(spec, start, goal, f"navigate from {start_text.strip()} to "
                                   f"{goal_text.strip()}", max_steps=max_steps)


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
