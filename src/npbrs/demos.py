"""Demonstration files: the documented JSON and ``.npz`` formats that ``npbrs segment`` reads.

JSON::

    {"format": "npbrs-demonstrations", "version": 1,
     "env": "four-rooms", "env_params": {"slip": 0.0},        # env_params optional
     "trajectories": [
        {"states": [s0, s1, ..., sT], "actions": [a0, ..., aT-1], "true_z": [z0, ...]},
        {"observations": [[row, col, ...], ...], "actions": [...]},   # or observation tuples
        {"states": [...], "observations": [...], "actions": [...]},   # or both
        ...]}

A trajectory gives its states as ids, as observation tuples (the env's state variables,
``domain.state_fields``: (row, col) of FrozenLake, (row, col, passenger, destination) of
Taxi) or as both; given both, every observation must be the tuple of the state at its step
(``domain.decode``), so a file stays one trajectory however it is read. ``true_z`` (the
skill behind each action) is optional and enables Hamming distances; it is given for every
trajectory or for none.

NPZ (``numpy.savez``; loaded with ``allow_pickle=False``): ``states`` int[N, T+1],
``actions`` int[N, T], ``lengths`` int[N] (default: all T), optional ``true_z`` int[N, T],
optional ``observations`` int[N, T+1, F] (F = the number of state fields; each step's
observation tuple, checked against ``states`` as in JSON), ``env`` (a string array) naming
the environment and optional ``env_params`` (a string array holding the JSON object).
Observation tuples are read with the domain only (`load_demonstrations` refuses them
without one); padding beyond a trajectory's length is ignored in every array.

Loading is strict: a file is loaded exactly as written or refused with one `InputError`
naming the file, the trajectory, the field and the offending value. Ids and labels are
integers (in JSON, integers as written: not ``true``, not ``29.0``, not ``"30"``; in NPZ,
arrays of an integer dtype), in [0, 2**31) as they are stored as int32, states in
[0, num_states) and actions in [0, num_actions) when the domain is known; ``env_params``
are the environment's constructor arguments, each of its type; no field is unknown. The
one transformation: the ``true_z`` labels are renumbered 0..L-1 in their order (labels 3,
7, 40 become 0, 1, 2), so the reference stays as small as the number of skills it names;
the Hamming distances it serves are invariant to relabelling.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from npbrs.envs.registry import check_env_name, check_env_params, make_domain
from npbrs.envs.tabular import Domain
from npbrs.errors import InputError
from npbrs.io import atomic_save_npz, atomic_write_json
from npbrs.loading import parse_json, read_json, read_npz
from npbrs.rl.trajectories import Trajectories, trajectories_from_lists

__all__ = [
    "Demonstrations",
    "load_demonstrations",
    "load_demonstrations_on_env",
    "save_demonstrations",
]

FORMAT = "npbrs-demonstrations"
VERSION = 1
JSON_FIELDS = ("format", "version", "env", "env_params", "trajectories")
TRAJECTORY_FIELDS = ("states", "observations", "actions", "true_z")
NPZ_ARRAYS = ("states", "actions", "lengths", "true_z", "observations", "env", "env_params")
#: The largest id or label a file may hold: they are stored as int32.
INT32_MAX = int(np.iinfo(np.int32).max)
_WHAT = {"states": "a state id", "actions": "an action id", "true_z": "a skill label"}


@dataclass
class Demonstrations:
    """Trajectories with the environment they belong to and an optional true segmentation."""

    env: str
    env_params: dict
    trajectories: Trajectories
    true_z: np.ndarray | None = None  # int[N, T], labels 0..L-1, -1 in the padding


def load_demonstrations(
    path: str | os.PathLike, domain: Domain | Callable | None = None
) -> Demonstrations:
    """Read and validate a demonstrations file; ``domain`` checks ids and decodes tuples.

    ``domain`` may also be a function ``(env, env_params) -> Domain``, called with what the
    file records once that is read and checked, for a domain that depends on them (see
    `load_demonstrations_on_env`)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such demonstrations file")
    if path.suffix == ".npz":
        return _load_npz(path, domain)
    if path.suffix == ".json":
        return _load_json(path, domain)
    raise InputError(f"{path}: demonstrations must be a .json or .npz file")


def load_demonstrations_on_env(
    path: str | os.PathLike,
    env: str,
    env_params: dict | None = None,
    *,
    given: str = "env_params",
) -> tuple[Demonstrations, Domain]:
    """The demonstrations file ``path`` and the domain it was made on: env ``env`` made
    with the parameters the file records (``gymnasium:FrozenLake-v1`` with
    ``map_name="8x8"`` has 64 states, not 16). ``env_params``, when given, must equal them
    (``given`` names them in the error, e.g. ``--env-kwargs``).

    Raises `InputError` for a file of another env, other parameters, or state or action ids
    the domain does not have."""
    path = Path(path)
    check_env_params(env, {} if env_params is None else env_params)  # the env itself first
    built: list[Domain] = []

    def domain_of(recorded_env: str, recorded_params: dict) -> Domain:
        if recorded_env != env:
            raise InputError(f"{path}: the demonstrations are for {recorded_env!r}, not {env!r}")
        if env_params is not None:
            params = check_env_params(env, env_params)
            if params != recorded_params:
                raise InputError(
                    f"{path}: was made with env parameters "
                    f"{json.dumps(recorded_params, sort_keys=True)}, not {given} "
                    f"{json.dumps(params, sort_keys=True)}"
                )
        built.append(make_domain(env, **recorded_params))
        return built[0]

    return load_demonstrations(path, domain_of), built[0]


def _resolve(domain, env: str, params: dict, path: Path) -> tuple[Domain | None, dict]:
    """The domain (a callable's, once the file's env and params are known) and the highest
    valid id of each field."""
    if callable(domain):  # a Domain is not callable
        domain = domain(env, params)
    elif domain is not None and env != domain.name:
        raise InputError(f"{path}: the demonstrations are for {env!r}, not {domain.name!r}")
    highest = {
        "states": INT32_MAX if domain is None else domain.num_states - 1,
        "actions": INT32_MAX if domain is None else domain.num_actions - 1,
        "true_z": INT32_MAX,
    }
    return domain, highest


def _shown(value) -> str:
    """A JSON value as written, shortened."""
    text = json.dumps(value)
    return text if len(text) <= 40 else f"{text[:37]}..."


def _bad_value(where: str, field: str, t: int, shown, highest: int) -> InputError:
    return InputError(
        f"{where}: {field}[{t}] = {shown} is not {_WHAT[field]} (valid: integers 0..{highest})"
    )


def _env(env, path: Path) -> str:
    try:
        return check_env_name(env)
    except InputError as err:
        raise InputError(f"{path}: {err}") from None


def _env_params(env: str, params, path: Path) -> dict:
    try:
        return check_env_params(env, params)
    except InputError as err:
        raise InputError(f"{path}: env_params: {err}") from None


def _unknown(names, known, where) -> None:
    unknown = sorted(set(names) - set(known))
    if unknown:
        raise InputError(f"{where}: unknown field {unknown[0]!r}; valid: {', '.join(known)}")


def _demonstrations(path: Path, env: str, params: dict, rows) -> Demonstrations:
    """Demonstrations of ``rows`` of checked (states, actions, true_z or None) arrays."""
    try:
        trajectories = trajectories_from_lists([r[0] for r in rows], [r[1] for r in rows])
    except InputError as err:
        raise InputError(f"{path}: {err}") from None
    z_list = [r[2] for r in rows]
    given = [z is not None for z in z_list]
    if not any(given):
        return Demonstrations(env, params, trajectories)
    if not all(given):
        raise InputError(
            f"{path}: trajectory {given.index(False)} has no true_z; true_z "
            "must be given for every trajectory or for none"
        )
    lengths = np.asarray(trajectories.lengths)
    for i, z in enumerate(z_list):
        if len(z) != lengths[i]:
            raise InputError(
                f"{path}: trajectory {i} has {lengths[i]} actions but {len(z)} true_z entries"
            )
    # the documented relabelling: 0..L-1 in the labels' order
    _, labels = np.unique(np.concatenate(z_list), return_inverse=True)
    true_z = np.full(tuple(trajectories.actions.shape), -1, np.int32)
    real = np.arange(true_z.shape[1])[None, :] < lengths[:, None]  # NumPy: no JAX compile
    true_z[real] = labels
    return Demonstrations(env, params, trajectories, true_z)


# ---------------------------------------------------------------------- JSON


def _load_json(path: Path, domain) -> Demonstrations:
    doc = read_json(path)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(f'{path}: not an npbrs demonstrations file (need "format": "{FORMAT}")')
    _unknown(doc, JSON_FIELDS, path)
    version = doc.get("version")
    if type(version) is not int or version != VERSION:  # not true, not 1.0
        raise InputError(f"{path}: version {_shown(version)} is not {VERSION}")
    env = _env(doc.get("env"), path)
    params = _env_params(env, doc.get("env_params", {}), path)
    domain, highest = _resolve(domain, env, params, path)
    items = doc.get("trajectories")
    if not isinstance(items, list) or not items:
        raise InputError(f'{path}: "trajectories" must be a non-empty list')
    rows = [
        _json_trajectory(item, f"{path}: trajectory {i}", domain, highest)
        for i, item in enumerate(items)
    ]
    return _demonstrations(path, env, params, rows)


def _json_trajectory(item, where: str, domain: Domain | None, highest: dict):
    if not isinstance(item, dict):
        raise InputError(f"{where} must be an object, got {_shown(item)}")
    _unknown(item, TRAJECTORY_FIELDS, where)
    if "actions" not in item or ("states" not in item and "observations" not in item):
        raise InputError(f'{where} needs "actions" and "states" or "observations" (or both)')
    if "states" in item:
        states = _json_integers(item["states"], where, "states", highest["states"])
        if "observations" in item:
            observations = _json_tuples(item["observations"], where, domain)
            if len(observations) != len(states):
                raise InputError(
                    f"{where} has {len(states)} states but {len(observations)} observations"
                )
            for t, (observation, state) in enumerate(zip(observations, states, strict=True)):
                if tuple(observation) != domain.decode(state):
                    raise _mismatch(where, t, observation, state, domain)
    else:
        states = _json_observations(item["observations"], where, domain)
    actions = _json_integers(item["actions"], where, "actions", highest["actions"])
    true_z = None
    if "true_z" in item:
        true_z = _json_integers(item["true_z"], where, "true_z", highest["true_z"])
    return states, actions, true_z


def _json_integers(values, where: str, field: str, highest: int) -> np.ndarray:
    if not isinstance(values, list):
        raise InputError(f"{where}: {field} must be a list of integers, got {_shown(values)}")
    for t, v in enumerate(values):
        if type(v) is not int or not 0 <= v <= highest:  # type: bool is an int subclass
            raise _bad_value(where, field, t, _shown(v), highest)
    return np.array(values, np.int64)


def _json_tuples(observations, where: str, domain: Domain | None) -> list[list[int]]:
    """``observations`` checked to be a list of lists of integers (not yet of states)."""
    if domain is None:
        raise InputError(f"{where}: observation tuples need the env to decode them")
    if not isinstance(observations, list):
        raise InputError(
            f"{where}: observations must be a list of observation tuples, got "
            f"{_shown(observations)}"
        )
    for t, observation in enumerate(observations):
        if not isinstance(observation, list) or any(type(v) is not int for v in observation):
            raise InputError(
                f"{where}: observations[{t}] = {_shown(observation)} is not a "
                f"list of integers ({', '.join(domain.state_fields)})"
            )
    return observations


def _json_observations(observations, where: str, domain: Domain | None) -> np.ndarray:
    states = []
    for t, observation in enumerate(_json_tuples(observations, where, domain)):
        try:
            states.append(domain.encode(observation))
        except InputError as err:
            raise InputError(f"{where}: observations[{t}]: {err}") from None
    return np.array(states, np.int64)


def _mismatch(where: str, t: int, observation, state: int, domain: Domain) -> InputError:
    return InputError(
        f"{where}: observations[{t}] = {_shown(list(observation))} does not "
        f"match states[{t}] = {state}, whose observation is "
        f"{_shown(list(domain.decode(state)))} "
        f"({', '.join(domain.state_fields)})"
    )


# ---------------------------------------------------------------------- NPZ


def _load_npz(path: Path, domain) -> Demonstrations:
    arrays = read_npz(path)
    _unknown(arrays, NPZ_ARRAYS, path)
    for name in ("states", "actions", "env"):
        if name not in arrays:
            raise InputError(f"{path}: missing array {name!r} (need states, actions, env)")
    env = _env(_npz_string(arrays, "env", path), path)
    params = {}
    if "env_params" in arrays:
        try:
            params = parse_json(_npz_string(arrays, "env_params", path))
        except (ValueError, RecursionError) as err:
            raise InputError(f"{path}: env_params is not valid JSON ({err})") from None
    params = _env_params(env, params, path)
    domain, highest = _resolve(domain, env, params, path)
    states, actions = _npz_integers(arrays, "states", path), _npz_integers(arrays, "actions", path)
    if (
        states.ndim != 2
        or actions.ndim != 2
        or states.shape != (actions.shape[0], actions.shape[1] + 1)
    ):
        raise InputError(
            f"{path}: states must be int[N, T+1] and actions int[N, T], got "
            f"{states.shape} and {actions.shape}"
        )
    num, steps = actions.shape
    if num == 0 or steps == 0:
        raise InputError(
            f"{path}: holds no trajectories or no actions (actions has shape {actions.shape})"
        )
    lengths = np.full(num, steps)
    if "lengths" in arrays:
        lengths = _npz_integers(arrays, "lengths", path)
        if lengths.shape != (num,):
            raise InputError(
                f"{path}: lengths must be int[N] = int[{num}], got shape {lengths.shape}"
            )
    true_z = None
    if "true_z" in arrays:
        true_z = _npz_integers(arrays, "true_z", path)
        if true_z.shape != actions.shape:
            raise InputError(
                f"{path}: true_z must have the shape of actions {actions.shape}, got {true_z.shape}"
            )
    observations = None
    if "observations" in arrays:
        if domain is None:
            raise InputError(f"{path}: observation tuples need the env to decode them")
        observations = _npz_integers(arrays, "observations", path)
        shape = (*states.shape, len(domain.state_fields))
        if observations.shape != shape:
            raise InputError(
                f"{path}: observations must be int[N, T+1, F] = int{list(shape)} "
                f"(F: {', '.join(domain.state_fields)}), got shape "
                f"{observations.shape}"
            )
    rows = []
    for i, n in enumerate(lengths):
        where = f"{path}: trajectory {i}"
        if not 1 <= n <= steps:
            raise InputError(f"{where}: lengths[{i}] = {n} is not a length (valid: 1..{steps})")
        row = _npz_row(states[i, : n + 1], where, "states", highest["states"])
        if observations is not None:
            given = observations[i, : n + 1]
            # a value outside int32 matches no state field (and a cast would wrap it)
            fits = (given >= -INT32_MAX - 1) & (given <= INT32_MAX)
            wrong = np.any(
                ~fits | (np.where(fits, given, 0).astype(np.int64) != domain.state_table[row]),
                axis=1,
            )
            if wrong.any():
                t = int(np.argmax(wrong))
                raise _mismatch(where, t, observations[i, t].tolist(), int(row[t]), domain)
        rows.append(
            (
                row,
                _npz_row(actions[i, :n], where, "actions", highest["actions"]),
                None
                if true_z is None
                else _npz_row(true_z[i, :n], where, "true_z", highest["true_z"]),
            )
        )
    return _demonstrations(path, env, params, rows)


def _npz_string(arrays: dict, name: str, path: Path) -> str:
    value = arrays[name]
    if value.ndim != 0 or value.dtype.kind != "U":
        raise InputError(
            f"{path}: {name} must be a string array (numpy.array(str)), got "
            f"dtype {value.dtype} and shape {value.shape}"
        )
    return str(value)


def _npz_integers(arrays: dict, name: str, path: Path) -> np.ndarray:
    value = arrays[name]
    if value.dtype.kind not in "iu":  # not bool, float, complex, string or object
        raise InputError(f"{path}: {name} must be an integer array, got dtype {value.dtype}")
    return value


def _npz_row(row: np.ndarray, where: str, field: str, highest: int) -> np.ndarray:
    bad = (row < 0) | (row > highest)
    if bad.any():
        t = int(np.argmax(bad))
        raise _bad_value(where, field, t, int(row[t]), highest)
    return row.astype(np.int64)


def save_demonstrations(
    path: str | os.PathLike, demos: Demonstrations, *, observations: bool = False
) -> Path:
    """Write ``demos`` as JSON (``.json``) or NPZ (``.npz``), atomically.

    ``observations``: also write each step's observation tuple (the env's state variables,
    decoded by the domain that ``demos.env`` and ``demos.env_params`` name, the one
    `load_demonstrations` checks them with); refused for a domain without a decoder, whose
    state table is only a layout for figures.
    """
    path = Path(path)
    if path.suffix not in (".json", ".npz"):
        raise InputError(f"{path}: demonstrations are written as .json or .npz")
    t = demos.trajectories
    lengths = np.asarray(t.lengths)
    states = np.asarray(t.states)
    table = _observation_table(demos, states) if observations else None
    if path.suffix == ".npz":
        arrays = {
            "states": states,
            "actions": np.asarray(t.actions),
            "lengths": lengths,
            "env": np.array(demos.env),
            "env_params": np.array(json.dumps(demos.env_params)),
        }
        if demos.true_z is not None:
            arrays["true_z"] = np.asarray(demos.true_z)
        if table is not None:
            arrays["observations"] = table[states].astype(np.int32)
        return atomic_save_npz(path, **arrays)
    items = []
    for i, n in enumerate(lengths):
        item = {
            "states": states[i, : n + 1].tolist(),
            "actions": np.asarray(t.actions[i, :n]).tolist(),
        }
        if table is not None:
            item["observations"] = table[states[i, : n + 1]].tolist()
        if demos.true_z is not None:
            item["true_z"] = np.asarray(demos.true_z[i, :n]).tolist()
        items.append(item)
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "env": demos.env,
        "env_params": demos.env_params,
        "trajectories": items,
    }
    return atomic_write_json(path, doc)


def _observation_table(demos: Demonstrations, states: np.ndarray) -> np.ndarray:
    """The state table of the domain ``demos`` names, checked to decode ``states``."""
    domain = make_domain(demos.env, **demos.env_params)
    if not domain.decoded:
        raise InputError(
            f"{demos.env}: npbrs knows no decoder of its states into the env's "
            "own variables, so it has no observations to write"
        )
    if states.min() < 0 or states.max() >= domain.num_states:
        raise InputError(
            f"state ids must lie in [0, {domain.num_states}) to be decoded, got "
            f"{states.min()}..{states.max()}"
        )
    return np.asarray(domain.state_table, np.int64)
