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
    assert keys == {
        "count": "an integer",
        "cap": "an integer or none",
        "names": "words, comma-separated",
        "flag": "true or false",
        "inner.rate": "a number",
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
        (["count=2.5"], "--set: count='2.5' is not valid; count must be an integer"),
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
        ["taxi", "--out", "o", "--episodes", "7", "--set", "learner.discount=0.5"]
    )
    from npbrs.commands.taxi import FLAGS, Config, config_from_flags

    config = apply_set(config_from_flags(Config(), args, FLAGS), args.set)
    assert (config.learner.episodes, config.learner.discount) == (7, 0.5)
