"""Inference settings of NPBRS compared on the same demonstrations, over several seeds.

    settings = [parse_setting("prior:birth_proposal=prior"), parse_setting("data")]
    with make_executor("local", workers=2) as executor:
        result = compare("demos.json", "four-rooms", settings, seeds=3, executor=executor)
    result.write("out/")            # comparison.md, .csv, .json and .png (`compare_report`)

The env is any `npbrs.envs.registry.make_domain` name (``four-rooms``, ``gymnasium:Taxi-v4``,
...), with the parameters the demonstrations record (``env_params``, which a caller may
also give, and which must then be the same).

A setting is a name and ``key=value`` changes to the defaults (`setting_keys`): every
scalar field of `NPBRSConfig` (``birth_proposal=prior``, ``reward_update=mala``,
``max_skills=6``, ``fixed_kappa=none``), the fields of its Gamma hyperpriors and of its
soft value iteration as dotted keys (``kappa_prior.shape=10``, ``soft_vi.discount=0.95``),
the run keys ``chains``, ``samples``, ``warmup`` and ``max_skills_limit`` (as in
`npbrs.bphmm.segment`), and ``reward_features``, the feature map phi of the skills' rewards
(`npbrs.envs.features.FEATURE_MAPS`: ``states`` one-hot, the default, the coarser
``tiles2``, ``tiles3``, or ``variables``, one-hot per state variable, e.g. Taxi's).

Every setting runs with seeds ``seed, seed + 1, ..., seed + seeds - 1`` -- the same seeds
for every setting, so they are compared on equal footing, and a row can be rerun alone with
``npbrs segment --seed S``. One (setting, seed) run is one executor job
(`npbrs.executors`), deterministic in its inputs, so every column but the timing ones
(``wall_seconds``, ``sweeps_per_second``, the ESS per second) is the same whatever the
executor.

Per run: wall seconds of the job; chain-sweeps per second (every chain's sweeps, the
warmup included, over `segment`'s wall time, compilation included, which dominates short
runs); R-hat and bulk ESS of the log joint and of K+ (`npbrs.diagnostics`), and each ESS
per second of sampling (`segment`'s wall time less its compilation); K+ and K_max
of the chosen state, its log joint; the Hamming distance to the true segmentation when the
demonstrations carry it (``n/a`` otherwise); the predictive fit, PSIS-LOO over
trajectories (`npbrs.diagnostics.predictive_fit`): elpd_loo with its standard error, p_loo
and the number of trajectories with Pareto k > 0.7. Per setting: the mean, minimum and
maximum over seeds. Per seed: the settings ranked by `arviz.compare` (elpd_loo, its
difference to the best and that difference's standard error, stacking weights).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from npbrs.demos import Demonstrations, load_demonstrations_on_env
from npbrs.envs import make_domain
from npbrs.envs.features import reward_features
from npbrs.envs.registry import check_env_params
from npbrs.errors import InputError
from npbrs.experiments.compare_report import (
    COLUMNS,
    TIMING_COLUMNS,
    ComparisonResult,
    format_value,
)
from npbrs.experiments.inference_settings import (
    MAX_SETTINGS,
    RUN_KEYS,
    Setting,
    parse_setting,
    setting_keys,
)
from npbrs.io import say
from npbrs.limits import MAX_SEEDS, check_int, check_seeds
from npbrs.loading import parse_json
from npbrs.rl.trajectories import Trajectories

if TYPE_CHECKING:
    from npbrs.executors import Executor

# Setting, RUN_KEYS, ... (`npbrs.experiments.inference_settings`) and ComparisonResult with
# its columns (`npbrs.experiments.compare_report`) are this module's too: what `compare`
# takes and gives.
__all__ = [
    "Setting",
    "ComparisonResult",
    "RUN_KEYS",
    "COLUMNS",
    "TIMING_COLUMNS",
    "setting_keys",
    "parse_setting",
    "compare",
    "run_job",
    "rank_by_predictive_fit",
]

# ---------------------------------------------------------------------- the env


def _json_text(params: dict) -> str:
    return json.dumps(params, sort_keys=True)


def _plain_params(env: str, params: dict) -> dict:
    """``params`` as plain JSON values (tuples become lists), as a worker process or a Ray
    node rebuilds the domain from them and comparison.json records them."""
    try:
        return parse_json(json.dumps(params, allow_nan=False))
    except (TypeError, ValueError):
        raise InputError(f"the parameters of {env} must be JSON values, got {params!r}") from None


# ---------------------------------------------------------------------- one job


def _job(setting: Setting, demos: Demonstrations, seed: int) -> dict:
    """The plain, picklable description of one run (NumPy arrays, no JAX arrays)."""
    trajectories = {
        name: np.asarray(getattr(demos.trajectories, name)) for name in Trajectories._fields
    }
    return {
        "setting": setting,
        "seed": int(seed),
        "env": demos.env,
        "env_params": _plain_params(demos.env, demos.env_params),
        "trajectories": trajectories,
        "true_z": None if demos.true_z is None else np.asarray(demos.true_z),
    }


def _number(value):
    """A finite float, or None (an undefined R-hat, a missing Hamming distance)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def run_job(job: dict) -> dict:
    """One (setting, seed) run of NPBRS: the row of the comparison table, and under
    ``"log_likelihood"`` its pointwise log-likelihood float[chain, draw, trajectory] (for
    `arviz.compare`; not a column).

    A module-level function of plain data, so any executor can run it.
    """
    import jax.numpy as jnp

    from npbrs.bphmm.segment import RunSettings, SegmentProblem, segment
    from npbrs.diagnostics import convergence_report, loo_summary
    from npbrs.envs import free_running_mdp

    started = time.perf_counter()
    setting: Setting = job["setting"]
    domain = make_domain(job["env"], **job["env_params"])
    trajectories = Trajectories(
        *(jnp.asarray(job["trajectories"][name]) for name in Trajectories._fields)
    )
    result = segment(
        SegmentProblem(trajectories, free_running_mdp(domain),
                       jnp.asarray(reward_features(domain, setting.reward_features)),
                       reference_modes=job["true_z"],
                       domain={"env": domain.name, "params": dict(domain.params)}),
        setting.config,
        RunSettings(num_chains=setting.chains, num_samples=setting.samples,
                    num_warmup=setting.warmup, seed=job["seed"],
                    max_skills_limit=setting.max_skills_limit, start=setting.start),
    )  # fmt: skip
    if result.run["interrupted"]:
        raise KeyboardInterrupt  # a partial chain is not a row of the table
    idata = result.to_inference_data()
    _, numbers = convergence_report(idata)
    loo = loo_summary(idata, f"setting {setting.name}")
    # Every chain's sweeps, each warmup (a K_max growth warms up again) and the kept ones.
    warmups = len(result.run["max_skills_history"]) * result.run["num_warmup"]
    chain_sweeps = result.run["num_chains"] * (warmups + result.run["num_samples"])
    sampling = max(float(result.run["wall_seconds"]), 1e-9)
    # ESS per second of sampling: segment's wall time less its compilation
    running = max(sampling - float(result.run["compile_seconds"]), 1e-9)

    def per_second(ess):
        return None if ess is None else round(ess / running, 3)

    ess_log_joint = _number(numbers.get("ess_log_joint"))
    ess_num_skills = _number(numbers.get("ess_num_skills"))
    return {
        "setting": setting.name,
        "seed": int(job["seed"]),
        "wall_seconds": round(time.perf_counter() - started, 3),
        "sweeps_per_second": round(chain_sweeps / sampling, 3),
        "rhat_log_joint": _number(numbers.get("rhat_log_joint")),
        "ess_log_joint": ess_log_joint,
        "rhat_num_skills": _number(numbers.get("rhat_num_skills")),
        "ess_num_skills": ess_num_skills,
        "ess_per_second_log_joint": per_second(ess_log_joint),
        "ess_per_second_num_skills": per_second(ess_num_skills),
        "num_skills": int(result.num_skills),
        "max_skills": int(result.config.max_skills),
        "log_joint": float(result.log_joint),
        "hamming": _number(result.hamming()),
        "elpd_loo": _number(loo["elpd_loo"]),
        "elpd_loo_se": _number(loo["se"]),
        "p_loo": _number(loo["p_loo"]),
        "pareto_k_bad": loo["pareto_k_bad"],
        "log_likelihood": np.asarray(result.draws["log_likelihood"], np.float32),
    }


def rank_by_predictive_fit(log_likelihoods: dict[str, np.ndarray]) -> list[dict]:
    """`arviz.compare` of runs on the same demonstrations, from their pointwise
    log-likelihoods (setting name -> float[chain, draw, trajectory]): one dict per setting,
    best first, with rank, elpd_loo, se, elpd_diff (to the best), dse (its standard
    error), p_loo, stacking weight and ArviZ's warning flag (Pareto k > 0.7 somewhere)."""
    import warnings

    import arviz as az

    from npbrs.diagnostics.predictive_fit import LOG_LIKELIHOOD_VARIABLE, loo_inference_data

    runs = {name: loo_inference_data(ll) for name, ll in log_likelihoods.items()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # Pareto k: reported per setting
        # an overflow in its Pareto fit gives weight 0, dropped (see `loo_summary`)
        warnings.filterwarnings("ignore", message="overflow encountered", category=RuntimeWarning)
        table = az.compare(runs, var_name=LOG_LIKELIHOOD_VARIABLE)
    return [
        {
            "setting": str(name),
            "rank": int(row["rank"]),
            **{
                key: _number(row[key])
                for key in ("elpd_loo", "se", "elpd_diff", "dse", "p_loo", "weight")
            },
            "warning": bool(row["warning"]),
        }
        for name, row in table.iterrows()
    ]


def check_run(settings: list[Setting], seeds: int, seed: int) -> None:
    """Raise `InputError` unless the settings have distinct names and the seeds are valid."""
    if not settings:
        raise InputError("give at least one --setting NAME:key=value,...")
    names = [s.name for s in settings]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise InputError(
            f"setting names must be distinct; {', '.join(repeated)} is given more than once"
        )
    if len(settings) > MAX_SETTINGS:
        raise InputError(f"at most {MAX_SETTINGS} settings, got {len(settings)}")
    check_int("--seeds", seeds, 1, MAX_SEEDS)
    check_seeds(seeds, seed)


def compare(
    demos: str | os.PathLike | Demonstrations,
    env: str,
    settings: Iterable[Setting | str],
    *,
    env_params: dict | None = None,
    seeds: int = 2,
    seed: int = 0,
    executor: Executor | None = None,
    progress: bool = False,
    description: str | None = None,
) -> ComparisonResult:
    """Run every setting on ``demos`` with seeds ``seed .. seed + seeds - 1``.

    Args:
        demos: a demonstrations file (``.json``/``.npz``, `npbrs.demos`) or `Demonstrations`.
        env: the domain name the demonstrations belong to (any `make_domain` takes:
            ``four-rooms``, ``gymnasium:Taxi-v4``, ...).
        env_params: its parameters; default: the ones the demonstrations record, which
            they must equal when given.
        settings: `Setting` objects (or ``"NAME:key=value,..."`` strings), distinct names.
        seeds, seed: how many seeds, from which.
        executor: an `npbrs.executors.Executor` (default: serial, in this process).
        progress: a line on stderr per finished run.
        description: how the tables name the demonstrations (default: the file's name).
    """
    from npbrs.executors import SerialExecutor
    from npbrs.io import run_metadata

    started = time.perf_counter()
    settings = [s if isinstance(s, Setting) else parse_setting(s) for s in settings]
    check_run(settings, seeds, seed)
    if isinstance(demos, Demonstrations):
        if demos.env != env:
            raise InputError(f"the demonstrations are for {demos.env!r}, not {env!r}")
        params = check_env_params(env, demos.env_params)
        if env_params is not None and check_env_params(env, env_params) != params:
            raise InputError(
                f"the demonstrations were made with env parameters "
                f"{_json_text(params)}, not env_params "
                f"{_json_text(check_env_params(env, env_params))}"
            )
        domain = make_domain(env, **params)
        demos.trajectories.validate(domain.num_states, domain.num_actions)
    else:
        description = description or Path(demos).name
        demos, domain = load_demonstrations_on_env(demos, env, env_params)
    num_trajectories = demos.trajectories.num_trajectories
    for setting in settings:  # e.g. cells+flags on Taxi: refused before any job starts
        try:
            reward_features(domain, setting.reward_features)
        except InputError as err:
            raise InputError(f"--setting {setting.name}: {err}") from None
        if setting.start == "per-trajectory" and setting.config.max_skills < num_trajectories:
            raise InputError(
                f"--setting {setting.name}: start=per-trajectory needs "
                f"max_skills >= the {num_trajectories} trajectories, got "
                f"{setting.config.max_skills}"
            )
    description = description or (
        f"{demos.trajectories.num_trajectories} demonstrations ({demos.env})"
    )
    seed_list = [seed + j for j in range(seeds)]
    # Seed-major order: the first jobs are one per setting, so parallel workers compile
    # different settings first and later seeds reuse the compiled programs.
    order = [(s, j) for j in range(seeds) for s in range(len(settings))]
    jobs = [_job(settings[s], demos, seed_list[j]) for s, j in order]
    executor = SerialExecutor() if executor is None else executor

    finished = [0]

    def done(index: int, row: dict) -> None:
        finished[0] += 1
        ham = format_value(row["hamming"], "hamming")
        rhat = format_value(row["rhat_log_joint"], "rhat_log_joint")
        say(
            progress,
            f"[{finished[0]}/{len(jobs)}] {row['setting']} seed {row['seed']}: "
            f"K+ {row['num_skills']}, Hamming {ham}, R-hat(log joint) {rhat}, "
            f"{row['wall_seconds']:.1f} s",
        )

    say(
        progress,
        f"{len(settings)} settings x {seeds} seeds on "
        f"{demos.trajectories.num_trajectories} demonstrations: {len(jobs)} NPBRS "
        f"runs, {executor.describe()}",
    )
    results = executor.map(run_job, jobs, on_done=done)
    log_likelihoods = {(row["setting"], row["seed"]): row.pop("log_likelihood") for row in results}
    by_key = {(row["setting"], row["seed"]): row for row in results}
    rows = [by_key[(s.name, sd)] for s in settings for sd in seed_list]  # setting-major
    rankings = {}
    if len(settings) > 1:
        rankings = {
            sd: rank_by_predictive_fit({s.name: log_likelihoods[(s.name, sd)] for s in settings})
            for sd in seed_list
        }
    config = {
        "env": env,
        "env_params": _plain_params(env, domain.params),
        "demonstrations": description,
        "seeds": seeds,
        "settings": [s.to_json() for s in settings],
    }
    # Where it ran is not part of the config: the table is the same on every executor.
    metadata = {
        **run_metadata(config, seed, time.perf_counter() - started),
        "executor": {"kind": executor.kind, "workers": executor.workers},
    }
    return ComparisonResult(
        settings,
        seed_list,
        rows,
        metadata,
        description,
        has_truth=demos.true_z is not None,
        rankings=rankings,
    )
