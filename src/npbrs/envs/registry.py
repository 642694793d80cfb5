"""Domains by name, as the CLI and saved files refer to them."""

from __future__ import annotations

from npbrs.envs.codegame import make_code_game_world
from npbrs.envs.gridworld import make_four_rooms, make_grid_world
from npbrs.envs.tabular import Domain
from npbrs.errors import InputError

__all__ = ["DOMAINS", "make_domain"]

DOMAINS = {
    "grid-world": make_grid_world,
    "four-rooms": make_four_rooms,
    "code-game-world": make_code_game_world,
}


def make_domain(name: str, **params) -> Domain:
    """Build a domain by name with its constructor arguments (``password``, ``slip``)."""
    if name not in DOMAINS:
        raise InputError(f"unknown env {name!r}; valid: {', '.join(DOMAINS)}")
    if "password" in params and name != "code-game-world":
        params = {k: v for k, v in params.items() if k != "password"}
    return DOMAINS[name](**params)
