"""Domains by name, as the CLI and saved files refer to them: the built-in worlds
(`DOMAINS`) and any Gymnasium env with a tabular model, as ``gymnasium:ID`` (its
parameters are the keyword arguments of ``gymnasium.make``; see `npbrs.envs.toy_text`)."""

from __future__ import annotations

import inspect
import numbers

from npbrs.envs.codegame import check_password, make_code_game_world
from npbrs.envs.gridworld import _check_slip, make_four_rooms, make_grid_world
from npbrs.envs.tabular import Domain
from npbrs.envs.toy_text import gymnasium_model, is_gymnasium_name
from npbrs.errors import InputError

__all__ = ["DOMAINS", "ENV_CHOICES", "check_env_name", "check_env_params", "make_domain"]

DOMAINS = {
    "grid-world": make_grid_world,
    "four-rooms": make_four_rooms,
    "code-game-world": make_code_game_world,
}


#: What ``--env`` accepts, as error messages and help texts say it.
ENV_CHOICES = ", ".join(DOMAINS) + ", or gymnasium:ID (a Gymnasium env with a tabular model)"


def check_env_name(name: object) -> str:
    """``name`` if it names a domain; `InputError` naming the valid ones otherwise."""
    if isinstance(name, str) and (
        name in DOMAINS or (is_gymnasium_name(name) and name != "gymnasium:")
    ):
        return name
    raise InputError(f"unknown env {name!r}; valid: {ENV_CHOICES}")


def _slip(value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(f"slip must be a number in [0, 1], got {value!r}")
    return _check_slip(value)


def _password(value) -> str:
    if not isinstance(value, str):
        raise InputError(f"password must be a string (a permutation of 'ABC'), got {value!r}")
    return check_password(value)


#: Every constructor argument's check: its type (a file may hold anything), then its range.
_CHECKS = {"slip": _slip, "password": _password}


def check_env_params(name: str, params: object) -> dict:
    """``params`` checked as `make_domain` takes them: a dict of the constructor arguments of
    env ``name``, each of its type and range (a ``password`` given to an env without one is
    dropped, as a code-game-world description carries it). Raises `InputError`."""
    check_env_name(name)
    if not isinstance(params, dict):
        raise InputError(f"env parameters must be a dict, got {params!r}")
    if is_gymnasium_name(name):  # the env itself is the judge of its keyword arguments
        gymnasium_model(name, **params)
        return dict(params)
    accepted = inspect.signature(DOMAINS[name]).parameters
    checked = {}
    for key, value in params.items():
        if key == "password" and key not in accepted:
            continue
        if key not in accepted:
            raise InputError(f"unknown parameter {key!r} of {name}; valid: {', '.join(accepted)}")
        checked[key] = _CHECKS[key](value)
    return checked


def make_domain(name: str, **params: object) -> Domain:
    """Build a domain by name with its constructor arguments (``password``, ``slip``; for
    ``gymnasium:ID`` the keyword arguments of ``gymnasium.make``)."""
    params = check_env_params(name, params)
    if is_gymnasium_name(name):
        return gymnasium_model(name, **params).domain
    return DOMAINS[name](**params)
