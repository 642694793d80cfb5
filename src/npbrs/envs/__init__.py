"""Environments: the `TabularMDP` arrays, grid-world, four-rooms, code-game-world, tasks, and
any Gymnasium env with a tabular model (`from_gymnasium`, or by name ``gymnasium:ID``)."""

from npbrs.envs.codegame import CODE_GAME_ACTIONS, GAME_CELLS, make_code_game_world
from npbrs.envs.gridworld import (
    CORNERS,
    FOUR_ROOMS_MAP,
    HALLWAYS,
    ROOMS,
    make_four_rooms,
    make_grid_world,
)
from npbrs.envs.registry import DOMAINS, make_domain
from npbrs.envs.tabular import Domain, TabularMDP
from npbrs.envs.tasks import (
    CURRICULUM,
    StateSet,
    Task,
    curriculum_task,
    free_running_mdp,
    make_mdp,
)
from npbrs.envs.toy_text import GymnasiumModel, from_gymnasium, gymnasium_model

__all__ = [
    "CODE_GAME_ACTIONS",
    "CORNERS",
    "CURRICULUM",
    "DOMAINS",
    "Domain",
    "FOUR_ROOMS_MAP",
    "GAME_CELLS",
    "GymnasiumModel",
    "HALLWAYS",
    "ROOMS",
    "StateSet",
    "TabularMDP",
    "Task",
    "curriculum_task",
    "from_gymnasium",
    "gymnasium_model",
    "make_code_game_world",
    "make_domain",
    "make_four_rooms",
    "make_grid_world",
    "free_running_mdp",
    "make_mdp",
]
