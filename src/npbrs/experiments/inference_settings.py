"""The inference settings `npbrs compare` runs: ``NAME:key=value,...`` into a `Setting`.

A setting's keys (`setting_keys`) are `NPBRSConfig`'s fields, dotted into its nested
dataclasses (``kappa_prior.shape``, ``soft_vi.discount``), and the run keys `RUN_KEYS`
(chains, sweeps, K_max's limit, the reward features, the start), in the ``key=value``
grammar of `npbrs.overrides`.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field

from npbrs.bphmm.segment import STARTS
from npbrs.bphmm.state import REWARD_UPDATES, NPBRSConfig
from npbrs.envs.features import FEATURE_MAPS
from npbrs.errors import InputError, check_choice
from npbrs.limits import MAX_CHAINS, MAX_SKILLS, MAX_SWEEPS, check_int
from npbrs.overrides import apply_overrides, config_keys, parse_assignments

__all__ = ["RUN_KEYS", "MAX_SETTINGS", "Setting", "setting_keys", "parse_setting", "check_name"]

#: Keys of a setting that configure the run rather than the model, with their defaults.
RUN_KEYS = {
    "chains": 4,
    "samples": 200,
    "warmup": 100,
    "max_skills_limit": None,
    "reward_features": "states",
    "start": "global",
}
_CHOICES = {
    "reward_update": REWARD_UPDATES,
    "birth_proposal": ("prior", "data"),
    "reward_features": FEATURE_MAPS,
    "start": STARTS,
}
_NAME = re.compile(r"^[A-Za-z0-9_.+-]+$")
#: Settings of one comparison at most (each runs --seeds times).
MAX_SETTINGS = 100


def setting_keys() -> dict[str, str]:
    """Every valid key of a setting -> what its value must be."""
    keys = config_keys(NPBRSConfig, _CHOICES)
    run = {
        "chains": "an integer",
        "samples": "an integer",
        "warmup": "an integer",
        "max_skills_limit": "an integer or none",
    }
    return {
        **keys,
        **run,
        **{key: "one of " + ", ".join(_CHOICES[key]) for key in ("reward_features", "start")},
    }


def check_name(name: str) -> None:
    """A setting's name names rows and columns: letters, digits and ``_ . + -``."""
    if not _NAME.match(name):
        raise InputError(
            f"--setting name {name!r}: use letters, digits and _ . + - only "
            "(it names rows and columns)"
        )


@dataclass(frozen=True)
class Setting:
    """One inference setting: a name, the NPBRS config, and the run's size.

    ``changes`` are the ``key=value`` pairs it was made from (for the tables)."""

    name: str
    config: NPBRSConfig = field(default_factory=NPBRSConfig)
    chains: int = RUN_KEYS["chains"]
    samples: int = RUN_KEYS["samples"]
    warmup: int = RUN_KEYS["warmup"]
    max_skills_limit: int | None = None
    reward_features: str = RUN_KEYS["reward_features"]
    start: str = RUN_KEYS["start"]
    changes: tuple[tuple[str, object], ...] = ()

    def __post_init__(self):
        check_name(self.name)
        check_choice(f"--setting {self.name}: reward_features", self.reward_features, FEATURE_MAPS)
        check_choice(f"--setting {self.name}: start", self.start, STARTS)
        try:
            check_int("chains", self.chains, 1, MAX_CHAINS)
            check_int("samples", self.samples, 1, MAX_SWEEPS)
            check_int("warmup", self.warmup, 0, MAX_SWEEPS)
            if self.max_skills_limit is not None:
                check_int("max_skills_limit", self.max_skills_limit, 1, MAX_SKILLS)
        except InputError as err:
            raise InputError(f"--setting {self.name}: {err}") from None
        limit = self.max_skills_limit
        if limit is not None and limit < self.config.max_skills:
            raise InputError(
                f"--setting {self.name}: max_skills_limit ({limit}) must be at "
                f"least max_skills ({self.config.max_skills})"
            )

    def describe(self) -> str:
        """``key=value, ...`` of the changes, or ``defaults``."""
        return ", ".join(f"{k}={v}" for k, v in self.changes) or "defaults"

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "changes": dict(self.changes),
            "config": dataclasses.asdict(self.config),
            "chains": self.chains,
            "samples": self.samples,
            "warmup": self.warmup,
            "max_skills_limit": self.max_skills_limit,
            "reward_features": self.reward_features,
            "start": self.start,
        }


def parse_setting(
    text: str,
    *,
    chains: int = RUN_KEYS["chains"],
    samples: int = RUN_KEYS["samples"],
    warmup: int = RUN_KEYS["warmup"],
) -> Setting:
    """A `Setting` from ``NAME`` or ``NAME:key=value,key=value`` (keys: `setting_keys`).

    ``chains``, ``samples`` and ``warmup`` are the defaults of the run keys.
    """
    name, _, body = str(text).partition(":")
    name = name.strip()
    if not name:
        raise InputError(f"--setting {text!r}: give it a name, NAME:key=value,key=value")
    check_name(name)
    where = f"--setting {name}"
    values = parse_assignments(
        filter(None, (part.strip() for part in body.split(","))), setting_keys(), where
    )
    run = {
        "chains": chains,
        "samples": samples,
        "warmup": warmup,
        "max_skills_limit": None,
        "reward_features": RUN_KEYS["reward_features"],
        "start": RUN_KEYS["start"],
    }
    model = {key: value for key, value in values.items() if key not in run}
    run.update({key: value for key, value in values.items() if key in run})
    config = apply_overrides(NPBRSConfig(), model, where)
    return Setting(name, config, changes=tuple(values.items()), **run)
