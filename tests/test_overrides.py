"""One ``key=value`` grammar (`npbrs.overrides`) and declared field bounds (`npbrs.settings`).

Every command with a config takes a repeatable ``--set KEY=VALUE`` (dotted keys reach nested
settings), lists every key with its default in ``--help``, and refuses an unknown key or a
bad value with one line naming the key and what is valid, exit 2, before writing anything.
"""

from dataclasses import dataclass, field

import pytest

from npbrs.cli import build_parser, main
from npbrs.commands.arguments import apply_set
from npbrs.curriculum import CurriculumConfig
from npbrs.errors import InputError
from npbrs.overrides import apply_overrides, config_keys, key_defaults, parse_assignments
from npbrs.rl import LearnerConfig
from npbrs.settings import Validated, setting
from npbrs.skills import OptionsConfig

COMMANDS = ("curriculum", "discover", "hallway-options", "protocol", "taxi", "reward-recovery")


@dataclass(frozen=True)
class Inner(Validated):
    rate: float = setting(0.5, low=0.0, high=1.0, low_open=True)
    kind: str = setting("a", choices=("a", "b"))


@dataclass(frozen=True)
class Outer(Validated):
    count: int = setting(3, low=1, high=10)
    cap: int | None = setting(None, low=1, high=5)
    names: tuple[str, ...] = ("x",)
    flag: bool = setting(True)
    inner: Inner = field(default_factory=Inner)


def test_keys_values_and_nested_replacement():
    keys = config_keys(Outer)
    assert keys == {  # with the bounds each field declares
        "count": "an integer in [1, 10]",
        "cap": "an integer in [1, 5] or none",
        "names": "words, comma-separated",
        "flag": "true or false",
        "inner.rate": "a number in (0, 1]",
        "inner.kind": "one of a, b",
    }
    values = parse_assignments(
        ["count=4", "cap=none", "names=p,q", "flag=false", "inner.rate=0.25"], keys, "--set"
    )
    config = apply_overrides(Outer(), values)
    assert config == Outer(4, None, ("p", "q"), False, Inner(0.25, "a"))
    assert key_defaults(config)["inner.rate"] == 0.25


@pytest.mark.parametrize(
    "items, message",
    [
        (["counts=2"], "--set: unknown key 'counts'; valid keys: count, cap, names, flag,"),
        (["count=2.5"], "--set: count='2.5' is not valid; count must be an integer in [1, 10]"),
        (["count"], "--set: 'count' is not key=value"),
        (["count=1", "count=2"], "--set: key 'count' is given twice"),
        (["flag=yes"], "flag must be true or false"),
    ],
)
def test_bad_assignments_name_the_key(items, message):
    with pytest.raises(InputError) as err:
        parse_assignments(items, config_keys(Outer), "--set")
    assert message in str(err.value)


@pytest.mark.parametrize(
    "values, message",
    [
        ({"count": 11}, "--set: count must be an integer in [1, 10], got 11"),
        ({"cap": 0}, "--set: cap must be an integer in [1, 5], got 0"),
        ({"inner.rate": 0.0}, "--set: inner.rate must be a finite number in (0, 1], got 0.0"),
        ({"inner.kind": "c"}, "--set: inner.kind must be one of a, b, got 'c'"),
    ],
)
def test_declared_bounds_are_checked(values, message):
    with pytest.raises(InputError) as err:
        apply_overrides(Outer(), values)
    assert str(err.value) == message


def test_curriculum_nested_options_and_learner_fields():
    config = apply_set(
        CurriculumConfig(),
        ["options.nu=0.2", "learner.discount=0.95", "learner.q_init=-5", "npbrs.chains=2"],
    )
    assert config.options == OptionsConfig(nu=0.2, initiation_reach=0.9)
    assert config.learner.discount == 0.95 and config.learner.q_init == -5.0
    assert config.arm_learner(q_init=0.0).discount == 0.95 and config.npbrs.chains == 2
    # A block's field under its old, undotted name: one line naming the new key.
    with pytest.raises(
        InputError,
        match=r"^--set: unknown key 'discount' \(now "
        r"'learner.discount'\); valid keys: tasks, ",
    ):
        apply_set(CurriculumConfig(), ["discount=0.95"])
    with pytest.raises(InputError, match="learning_rate must be a finite number in"):
        LearnerConfig(learning_rate=0.0)


@pytest.mark.parametrize("command", COMMANDS)
def test_help_lists_every_key_with_its_default(command, capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args([command, "--help"])
    out = capsys.readouterr().out
    assert "--set KEY=VALUE" in out and "settings (--set KEY=VALUE), with their defaults:" in out
    assert "  seed=0" in out


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize(
    "assignment, message",
    [
        ("no_such_key=1", "--set: unknown key 'no_such_key'; valid keys: "),
        ("seed=x", "--set: seed='x' is not valid; seed must be an integer"),
    ],
)
def test_cli_bad_set_is_one_line_exit_2(command, assignment, message, tmp_path, capsys):
    out = tmp_path / "out"
    assert main([command, "--out", str(out), "--set", assignment]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"npbrs {command}: error: {message}") and len(err.splitlines()) == 1
    assert not out.exists()


def test_cli_set_reaches_a_nested_key(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["discover", "--out", str(out), "--set", "options.nu=2"]) == 2
    assert "--set: options.nu must lie in (0, 1], got 2.0" in capsys.readouterr().err


def test_flags_take_their_bounds_and_defaults_from_the_config(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["hallway-options", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "episodes per run (default 200; 1-100000)" in text  # LearnerConfig's
    assert "learner.episodes=200" in text
    args = build_parser().parse_args(
        ["taxi", "--out", "o", "--episodes", "17", "--set", "learner.discount=0.5"]
    )
    from npbrs.commands.taxi import config_of

    config = config_of(args)
    assert (config.learner.episodes, config.learner.discount) == (17, 0.5)


@pytest.mark.parametrize(
    "command, assignment, key",
    [
        ("discover", "chains=3", "npbrs.chains"),
        ("discover", "demos=3", "demonstrations.demos"),
        ("discover", "learn_episodes=5", "demonstrations.teacher_episodes"),
        ("discover", "first_episodes=5", "metrics.first_episodes"),
        ("taxi", "features=states", "npbrs.reward_features"),
        ("taxi", "until_rhat=1.1", "npbrs.until_rhat"),
        ("hallway-options", "first_episodes=5", "metrics.first_episodes"),
    ],
)
def test_an_old_flat_key_names_its_nested_key(command, assignment, key, tmp_path, capsys):
    """The experiments' configs were flat: an old key is refused with the key it is now."""
    out = tmp_path / "out"
    assert main([command, "--out", str(out), "--set", assignment]) == 2
    err = capsys.readouterr().err.strip()
    old = assignment.split("=")[0]
    assert err.startswith(f"npbrs {command}: error: --set: unknown key '{old}' (now '{key}')")
    assert len(err.splitlines()) == 1 and not out.exists()


def test_experiment_flags_set_the_nested_keys():
    from npbrs.commands import discover, taxi

    args = build_parser().parse_args(
        "discover --out o --demos 7 --learn-episodes 9 --chains 3 --samples 5 --warmup 4 "
        "--max-skills 6 --episodes 20 --set metrics.first_episodes=20".split()
    )
    config = discover.config_of(args)
    assert (config.demonstrations.demos, config.demonstrations.teacher_episodes) == (7, 9)
    assert (config.npbrs.chains, config.npbrs.samples, config.npbrs.warmup) == (3, 5, 4)
    assert (config.npbrs.max_skills, config.learner.episodes) == (6, 20)
    assert config.metrics.first_episodes == 20
    args = build_parser().parse_args(
        "taxi --out o --demos 8 --features states --chains 2 --warmup 10 --samples 20 "
        "--until-rhat 1.2 --max-sweeps 900 --max-skills 5".split()
    )
    npbrs = taxi.config_of(args).npbrs
    assert (npbrs.reward_features, npbrs.chains, npbrs.warmup, npbrs.samples) == (
        "states",
        2,
        10,
        20,
    )
    assert (npbrs.until_rhat, npbrs.max_sweeps, npbrs.max_skills) == (1.2, 900, 5)
    assert taxi.config_of(args).demos == 8
    args = build_parser().parse_args(["taxi", "--out", "o", "--set", "npbrs.until_rhat=none"])
    assert taxi.config_of(args).npbrs.settings(0).max_sweeps is None  # a fixed-length run


def test_taxi_refuses_fewer_episodes_than_its_metrics_before_any_work(tmp_path, capsys):
    """Taxi's metrics average 10 episodes: fewer was a failure after NPBRS, now at once."""
    out = tmp_path / "out"
    assert main(["taxi", "--out", str(out), "--episodes", "7"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("error: metrics.first_episodes (10) cannot exceed learner.episodes (7)")
    assert len(err.splitlines()) == 1 and not out.exists()
