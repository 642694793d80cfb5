"""Demonstration files: the documented JSON and ``.npz`` formats that ``npbrs segment`` reads.

JSON::

    {"format": "npbrs-demonstrations", "version": 1,
     "env": "four-rooms", "env_params": {"slip": 0.0},        # env_params optional
     "trajectories": [
        {"states": [s0, s1, ..., sT], "actions": [a0, ..., aT-1], "true_z": [z0, ...]},
        {"observations": [[row, col, ...], ...], "actions": [...]},   # or observation tuples
        ...]}

``true_z`` (the skill behind each action) is optional and enables Hamming distances.

NPZ (``numpy.savez``; loaded with ``allow_pickle=False``): ``states`` int[N, T+1],
``actions`` int[N, T], ``lengths`` int[N] (default: all T), optional ``true_z`` int[N, T],
and ``env`` (a string array) naming the environment.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from npbrs.envs.registry import DOMAINS
from npbrs.envs.tabular import Domain
from npbrs.errors import InputError
from npbrs.io import atomic_save_npz, atomic_write_json
from npbrs.rl.trajectories import Trajectories, trajectories_from_lists

__all__ = ["Demonstrations", "load_demonstrations", "save_demonstrations"]

FORMAT = "npbrs-demonstrations"
VERSION = 1


@dataclass
class Demonstrations:
    """Trajectories with the environment they belong to and an optional true segmentation."""

    env: str
    env_params: dict
    trajectories: Trajectories
    true_z: np.ndarray | None = None  # int[N, T], -1 in the padding


def _check_env(env, where) -> str:
    if env not in DOMAINS:
        raise InputError(f"{where}: unknown env {env!r}; valid: {', '.join(DOMAINS)}")
    return env


def load_demonstrations(path, domain: Domain | None = None) -> Demonstrations:
    """Read and validate a demonstrations file; ``domain`` checks ids and decodes tuples."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such demonstrations file")
    if path.suffix == ".npz":
        demos = _load_npz(path)
    elif path.suffix == ".json":
        demos = _load_json(path, domain)
    else:
        raise InputError(f"{path}: demonstrations must be a .json or .npz file")
    if domain is not None:
        if demos.env != domain.name:
            raise InputError(
                f"{path}: the demonstrations are for {demos.env!r}, not {domain.name!r}"
            )
        try:
            demos.trajectories.validate(domain.num_states, domain.num_actions)
        except InputError as err:
            raise InputError(f"{path}: {err}") from None
    return demos


def _true_z(values, trajectories: Trajectories, where) -> np.ndarray | None:
    if values is None:
        return None
    lengths = np.asarray(trajectories.lengths)
    out = np.full(tuple(trajectories.actions.shape), -1, np.int32)
    for i, z in enumerate(values):
        try:
            z = np.asarray(z, np.int64).ravel()
        except (TypeError, ValueError):
            raise InputError(f"{where}: trajectory {i}: true_z must be integers") from None
        if len(z) != lengths[i]:
            raise InputError(f"{where}: trajectory {i} has {lengths[i]} actions but "
                             f"{len(z)} true_z entries")
        if len(z) and z.min() < 0:
            raise InputError(f"{where}: trajectory {i}: true_z must be non-negative skill ids")
        out[i, : lengths[i]] = z
    return out


def _load_json(path: Path, domain: Domain | None) -> Demonstrations:
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(
            f"{path}: not an npbrs demonstrations file (need \"format\": \"{FORMAT}\")"
        )
    if doc.get("version") != VERSION:
        raise InputError(f"{path}: version {doc.get('version')!r} is not {VERSION}")
    env = _check_env(doc.get("env"), path)
    items = doc.get("trajectories")
    if not isinstance(items, list) or not items:
        raise InputError(f"{path}: \"trajectories\" must be a non-empty list")
    states_list, actions_list, z_list = [], [], []
    for i, item in enumerate(items):
        if not isinstance(item, dict) or "actions" not in item:
            raise InputError(f"{path}: trajectory {i} needs \"actions\" and \"states\" or "
                             "\"observations\"")
        if "states" in item:
            states = item["states"]
        elif "observations" in item:
            if domain is None:
                raise InputError(f"{path}: observation tuples need the env to decode them")
            try:
                states = [domain.encode(o) for o in item["observations"]]
            except InputError as err:
                raise InputError(f"{path}: trajectory {i}: {err}") from None
        else:
            raise InputError(f"{path}: trajectory {i} needs \"states\" or \"observations\"")
        try:
            states_list.append(np.asarray(states, np.int64))
            actions_list.append(np.asarray(item["actions"], np.int64))
        except (TypeError, ValueError):
            raise InputError(
                f"{path}: trajectory {i}: states and actions must be integers"
            ) from None
        z_list.append(item.get("true_z"))
    try:
        trajectories = trajectories_from_lists(states_list, actions_list)
    except InputError as err:
        raise InputError(f"{path}: {err}") from None
    has_z = [z is not None for z in z_list]
    if any(has_z) and not all(has_z):
        raise InputError(f"{path}: true_z must be given for every trajectory or for none")
    true_z = _true_z(z_list, trajectories, path) if all(has_z) else None
    return Demonstrations(env, dict(doc.get("env_params") or {}), trajectories, true_z)


def _load_npz(path: Path) -> Demonstrations:
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (ValueError, OSError) as err:
        raise InputError(f"{path}: not a readable .npz without pickles ({err})") from None
    for key in ("states", "actions", "env"):
        if key not in arrays:
            raise InputError(f"{path}: missing array {key!r} (need states, actions, env)")
    env = _check_env(str(arrays["env"]), path)
    states, actions = arrays["states"], arrays["actions"]
    if states.ndim != 2 or actions.ndim != 2 or states.shape != (actions.shape[0],
                                                                 actions.shape[1] + 1):
        raise InputError(f"{path}: states must be int[N, T+1] and actions int[N, T], got "
                         f"{states.shape} and {actions.shape}")
    lengths = arrays.get("lengths", np.full(actions.shape[0], actions.shape[1]))
    bad_lengths = lengths.min() < 1 or lengths.max() > actions.shape[1]
    if lengths.shape != (actions.shape[0],) or bad_lengths:
        raise InputError(f"{path}: lengths must be int[N] in [1, T]")
    states_list = [states[i, : n + 1] for i, n in enumerate(lengths)]
    actions_list = [actions[i, :n] for i, n in enumerate(lengths)]
    trajectories = trajectories_from_lists(states_list, actions_list)
    true_z = None
    if "true_z" in arrays:
        if arrays["true_z"].shape != actions.shape:
            raise InputError(f"{path}: true_z must have the shape of actions {actions.shape}")
        true_z = _true_z([arrays["true_z"][i, :n] for i, n in enumerate(lengths)], trajectories,
                         path)
    params = json.loads(str(arrays["env_params"])) if "env_params" in arrays else {}
    return Demonstrations(env, params, trajectories, true_z)


def save_demonstrations(path, demos: Demonstrations) -> Path:
    """Write ``demos`` as JSON (``.json``) or NPZ (``.npz``), atomically."""
    path = Path(path)
    t = demos.trajectories
    lengths = np.asarray(t.lengths)
    if path.suffix == ".npz":
        arrays = {"states": np.asarray(t.states), "actions": np.asarray(t.actions),
                  "lengths": lengths, "env": np.array(demos.env),
                  "env_params": np.array(json.dumps(demos.env_params))}
        if demos.true_z is not None:
            arrays["true_z"] = np.asarray(demos.true_z)
        return atomic_save_npz(path, **arrays)
    if path.suffix != ".json":
        raise InputError(f"{path}: demonstrations are written as .json or .npz")
    items = []
    for i, n in enumerate(lengths):
        item = {"states": np.asarray(t.states[i, : n + 1]).tolist(),
                "actions": np.asarray(t.actions[i, :n]).tolist()}
        if demos.true_z is not None:
            item["true_z"] = np.asarray(demos.true_z[i, :n]).tolist()
        items.append(item)
    doc = {"format": FORMAT, "version": VERSION, "env": demos.env,
           "env_params": demos.env_params, "trajectories": items}
    return atomic_write_json(path, doc)

