"""``npbrs segment``: NPBRS on a demonstrations file; segments, posterior, diagnostics."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from npbrs.bphmm.convergence import ESS_MIN, RHAT_MAX, check_convergence_settings
from npbrs.bphmm.footprint import check_footprint, segment_footprint
from npbrs.bphmm.segment import STARTS, RunSettings, SegmentationResult, SegmentProblem, segment
from npbrs.bphmm.state import MAX_SPLIT_MERGE, MOVES, NPBRSConfig
from npbrs.commands.arguments import (
    NONE,
    add_env_arguments,
    count,
    rhat_or_none,
    seed,
    with_bounds,
)
from npbrs.demos import (
    Demonstrations,
    load_demonstrations,
    load_demonstrations_on_env,
    save_demonstrations,
)
from npbrs.diagnostics import convergence_report, loo_summary, plot_change_points, plot_traces
from npbrs.diagnostics.plots import default_title
from npbrs.envs import free_running_mdp
from npbrs.envs.features import FEATURE_MAPS, reward_features
from npbrs.errors import InputError
from npbrs.folders import output_folder
from npbrs.io import atomic_write_json, run_metadata, say, to_jsonable
from npbrs.limits import MAX_CHAINS, MAX_SKILLS, MAX_SWEEPS
from npbrs.rl.trajectories import Trajectories, concatenate_trajectories
from npbrs.signals import acknowledge

HELP = "segment demonstrations into skills with NPBRS (several chains, ArviZ diagnostics)"

#: Demonstrated steps from which the setup before the first sweep is long (the fits of the
#: birth pool and the starting skill, then the sweep's compilation), so it is announced.
LONG_SETUP_STEPS = 10**5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "demos",
        metavar="DEMOS",
        help="demonstrations file (.json or .npz), read with the domain of "
        "--env made with the env_params it records (--env-kwargs, when "
        "given, must equal them)",
    )
    add_env_arguments(parser, what="the environment the demonstrations were made in")
    parser.add_argument(
        "--features",
        choices=FEATURE_MAPS,
        default="states",
        help=f"the skills' reward features phi(s): {', '.join(FEATURE_MAPS)} "
        "(default states: one-hot over states; variables: one-hot per "
        "decoded state variable, e.g. Taxi's row, col, passenger and "
        "destination; see npbrs.envs.features)",
    )
    parser.add_argument("--out", required=True, help="output folder")
    chains, skills, first = count(1, MAX_CHAINS), count(1, MAX_SKILLS), seed()
    samples, warmup, sweeps = count(1, MAX_SWEEPS), count(0, MAX_SWEEPS), count(1, MAX_SWEEPS)
    split_merge = count(0, MAX_SPLIT_MERGE)
    parser.add_argument(
        "--chains", type=chains, default=4, help=with_bounds("chains (default %(default)s)", chains)
    )
    parser.add_argument(
        "--samples", type=samples, default=200, help=with_bounds("sweeps kept per chain", samples)
    )
    parser.add_argument(
        "--warmup", type=warmup, default=100, help=with_bounds("sweeps discarded per chain", warmup)
    )
    parser.add_argument(
        "--max-skills",
        type=skills,
        default=NPBRSConfig().max_skills,
        help=with_bounds("K_max, the number of skill slots", skills),
    )
    parser.add_argument(
        "--max-skills-limit",
        type=skills,
        default=None,
        help=with_bounds(
            "how far K_max may grow when births find every slot "
            "in use late in the warmup (default 4 x --max-skills)",
            skills,
        ),
    )
    parser.add_argument(
        "--until-rhat",
        type=rhat_or_none(),
        default=None,
        metavar="R",
        help=with_bounds(
            f"run until converged (default, R = {RHAT_MAX:g}, with 2 or more chains): "
            "after --warmup, blocks of sweeps until R-hat of the log joint and of K+ are "
            "<= R and both bulk ESS >= 100 on the last half of the sweeps (at least "
            "--samples), or --max-sweeps; none (the default with --chains 1, which has "
            "no chains to compare): exactly --warmup + --samples sweeps",
            rhat_or_none(),
        ),
    )
    parser.add_argument(
        "--max-sweeps",
        type=sweeps,
        default=None,
        help=with_bounds(
            "cap on sweeps per chain when running until converged "
            "(default 10 x (--warmup + --samples))",
            sweeps,
        ),
    )
    parser.add_argument(
        "--split-merge",
        type=split_merge,
        default=0,
        metavar="N",
        help=with_bounds(
            "split-or-merge proposals per sweep (default 0: off; "
            "about 4 converged the paper protocol faster, see "
            "docs/decisions.md)",
            split_merge,
        ),
    )
    parser.add_argument(
        "--start",
        choices=STARTS,
        default="global",
        help="where the chains start: global (default, NPBRS's one skill "
        "fitted to all demonstrations) or per-trajectory (every "
        "trajectory on its own skill; needs --max-skills >= the "
        "trajectories; not with --previous)",
    )
    parser.add_argument("--seed", type=first, default=0, help=with_bounds("seed", first))
    parser.add_argument(
        "--previous",
        metavar="DIR",
        help="an earlier `npbrs segment` output to continue from (iterative mode)",
    )


def run(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    if args.max_skills_limit is not None and args.max_skills_limit < args.max_skills:
        raise InputError("--max-skills-limit must be at least --max-skills")
    if args.start != "global" and args.previous:
        raise InputError(
            f"--start {args.start} is for a first run; --previous continues "
            "from the earlier result's state"
        )
    _resolve_sweeps(args)
    check_convergence_settings(
        args.until_rhat, args.max_sweeps, ESS_MIN, args.warmup, args.samples, args.chains
    )
    # The domain the file was made on: --env with the parameters the file records.
    demos, domain = load_demonstrations_on_env(
        args.demos, args.env, args.env_kwargs, given="--env-kwargs"
    )
    try:  # refused here, before --out exists (e.g. cells+flags on Taxi)
        features = reward_features(domain, args.features)
    except InputError as err:
        raise InputError(f"--features {args.features}: {err}") from None
    count = demos.trajectories.num_trajectories
    if args.start == "per-trajectory" and args.max_skills < count:
        raise InputError(
            f"--start per-trajectory needs --max-skills >= the {count} "
            f"trajectories, got {args.max_skills}"
        )
    description = {"env": domain.name, "params": dict(domain.params)}
    previous = previous_trajectories = None
    config = NPBRSConfig(max_skills=args.max_skills, split_merge_per_sweep=args.split_merge)
    if args.previous:
        previous = SegmentationResult.load(args.previous)
        if previous.domain != description:
            raise InputError(
                f"--previous {args.previous} was made on {previous.domain}, not on {description}"
            )
        previous_trajectories = load_demonstrations(
            Path(args.previous) / "demonstrations.npz", domain
        ).trajectories
        config = previous.config
        dim = previous.reward_weights.shape[1]
        if dim != features.shape[1]:  # its skills' rewards are over another feature map
            raise InputError(
                f"--previous {args.previous} has reward weights over {dim} "
                f"features, not the {features.shape[1]} of --features "
                f"{args.features}; give the --features it was run with"
            )
    parts = [demos.trajectories] + ([] if previous is None else [previous_trajectories])
    _check_memory(args, config, parts, features)
    steps = sum(int(p.lengths.sum()) for p in parts)
    say(
        steps >= LONG_SETUP_STEPS,
        f"NPBRS on {steps} steps: fitting the birth pool and the starting skill, then "
        "compiling the sweep (minutes on data this large)",
    )
    # The result set replaces --out as a unit: old results until the new ones are complete.
    with output_folder(args.out, command="segment") as staging:
        result = segment(
            SegmentProblem(demos.trajectories, free_running_mdp(domain), jnp.asarray(features),
                           reference_modes=demos.true_z, domain=description,
                           previous_trajectories=previous_trajectories),
            config,
            RunSettings(num_chains=args.chains, num_samples=args.samples,
                        num_warmup=args.warmup, seed=args.seed, progress_bar=True,
                        max_skills_limit=args.max_skills_limit, until_rhat=args.until_rhat,
                        max_sweeps=args.max_sweeps, start=args.start),
            previous,
        )  # fmt: skip
        if result.run["interrupted"]:
            acknowledge()  # the draws so far are the result: write them
        write_outputs(
            staging, result, demos, previous_trajectories, args, time.perf_counter() - started
        )
    out = Path(args.out)
    done = (
        f"{result.num_skills} skills; wrote {out}/segments.json, summary.json, "
        "posterior.nc, traces.png, change_points.png"
    )
    if result.run["interrupted"]:
        done = (
            f"interrupted after {result.run['num_samples']} of {_planned_draws(args)} draws "
            f"per chain; {done}"
        )
    print(done)
    return 0


def _planned_draws(args: argparse.Namespace) -> str:
    """The draws per chain a run was to keep: --samples, or at most those up to the cap."""
    if args.until_rhat is None:
        return str(args.samples)
    return f"at most {args.max_sweeps - args.warmup}"


def _resolve_sweeps(args: argparse.Namespace) -> None:
    """``args.until_rhat`` and ``args.max_sweeps`` as the run takes them: a threshold and
    its cap (by default 10 x (warmup + samples)), or None and None for a fixed number of
    sweeps. ``until_rhat`` not given is `RHAT_MAX` with 2 or more chains, None with one."""
    given = args.until_rhat is not None
    if not given:
        args.until_rhat = RHAT_MAX if args.chains >= 2 else NONE
    if args.until_rhat == NONE:
        args.until_rhat = None
        if args.max_sweeps is not None:
            why = "--until-rhat none" if given else "--chains 1 runs a fixed number of sweeps"
            raise InputError(
                f"--max-sweeps caps sampling until converged, and {why}: drop --max-sweeps"
                + ("" if given else ", or give 2 or more --chains")
            )
    elif args.chains < 2:
        raise InputError(
            "--until-rhat compares chains: give --chains 2 or more, or --until-rhat none"
        )
    elif args.max_sweeps is None:
        args.max_sweeps = 10 * (args.warmup + args.samples)


#: Copies of the reward features phi (float32[S, d]) a run holds besides the estimate of
#: `segment_footprint`, which has no term in S or d: the host array and the device's. With
#: one-hot features of 10**4 states (FrozenLake on a 100 x 100 map, phi 400 MB) the peak was
#: 785 MB above the same run's with ``variables`` (phi 8 MB).
FEATURE_COPIES = 2


def _check_memory(args, config: NPBRSConfig, parts, features) -> None:
    """Refuse a run whose estimated peak memory (`npbrs.bphmm.footprint`, plus the reward
    features) exceeds what the machine has, before any work: K_max may grow to the limit,
    and run-until-converged holds every sweep after the warmup."""
    limit = args.max_skills_limit or 4 * config.max_skills
    draws = args.samples if args.until_rhat is None else args.max_sweeps - args.warmup
    need = segment_footprint(
        sum(p.num_trajectories for p in parts),
        max(p.max_length for p in parts),
        limit,
        args.chains,
        draws,
    )
    need += FEATURE_COPIES * features.shape[0] * features.shape[1] * 4
    check_footprint(
        need,
        f"--chains, --{'samples' if args.until_rhat is None else 'max-sweeps'}"
        f", --max-skills-limit (K_max may grow to {limit}), the "
        "demonstrations or --features",
    )


def _arguments(args) -> dict:
    return {k: v for k, v in vars(args).items() if not k.startswith("_")}


def write_outputs(
    out: Path,
    result: SegmentationResult,
    demos: Demonstrations,
    previous_trajectories: Trajectories | None,
    args: argparse.Namespace,
    wall_seconds: float,
) -> None:
    idata = result.to_inference_data()
    messages, numbers = convergence_report(idata)
    n = result.modes.shape[0]
    segments = {
        "skills": [
            {
                "slot": int(k),
                "reward_weights": result.reward_weights[k].round(5).tolist(),
                "num_trajectories": int(result.features[:, k].sum()),
            }
            for k in result.active_skills
        ],
        "trajectories": [
            {
                "index": i,
                "previous": bool(result.frozen[i]),
                "z": result.modes[i, : int(result.lengths[i])].tolist(),
                "segments": [list(s) for s in result.segments(i)],
                "switches": result.switches(i),
            }
            for i in range(n)
        ],
    }
    atomic_write_json(out / "segments.json", segments)
    result.save(out)
    # The demonstrations this result covers, so a later run can continue from it.
    trajectories = demos.trajectories
    if previous_trajectories is not None:
        trajectories = concatenate_trajectories([previous_trajectories, demos.trajectories])
    save_demonstrations(
        out / "demonstrations.npz", Demonstrations(demos.env, demos.env_params, trajectories)
    )
    # titled by the folder the user named (``out`` is its staging folder)
    plot_traces(
        idata, out / "traces.png", title=default_title(idata, Path(args.out) / "traces.png")
    )
    plot_change_points(result, out / "change_points.png")
    history = result.run["max_skills_history"]
    if len(history) > 1:
        messages.append(
            f"K_max grew from {history[0]} to {history[-1]} skill slots during the warmup "
            "(births found every slot in use)."
        )
    if result.run["births_blocked"]:
        messages.append(
            f"K_max = {result.config.max_skills} skill slots (the --max-skills-limit) were all "
            f"in use when {result.run['births_blocked']} births were proposed after the "
            "warmup; the truncation may bind: rerun with a larger --max-skills-limit."
        )
    if result.run["interrupted"]:
        messages.append(
            f"interrupted: {result.run['num_samples']} of {_planned_draws(args)} draws per "
            "chain were kept; diagnostics use only those."
        )
    if args.until_rhat is not None and not result.run["converged"]:
        messages.append(
            f"not converged after --max-sweeps {args.max_sweeps} sweeps per chain "
            f"(R-hat <= {args.until_rhat:g} and ESS >= {ESS_MIN} were the target)."
        )
    rates = result.acceptance_rates()
    summary = {
        # the domain as built (the file's env_params when --env-kwargs was not given)
        **run_metadata(
            {
                "args": _arguments(args),
                "npbrs": result.config,
                "domain": result.domain,
                "reward_features": args.features,
            },
            args.seed,
            wall_seconds,
        ),
        "num_skills": result.num_skills,
        "rhat_log_joint": numbers.get("rhat_log_joint"),
        "rhat_num_skills": numbers.get("rhat_num_skills"),
        "ess_log_joint": numbers.get("ess_log_joint"),
        "ess_num_skills": numbers.get("ess_num_skills"),
        "hamming": result.hamming(),
        "loo": loo_summary(idata),
        "acceptance": {m: (None if np.isnan(rates[m]) else rates[m]) for m in MOVES},
        "births_blocked": result.run["births_blocked"],
        "max_skills_history": result.run["max_skills_history"],
        "interrupted": result.run["interrupted"],
        "converged": result.run["converged"],
        "until_rhat": result.run["until_rhat"],
        "num_warmup": result.run["num_warmup"],
        "num_samples": result.run["num_samples"],
        "chosen": result.run["chosen"],
        "compile_seconds": result.run["compile_seconds"],
        "warnings": messages,
        "sampling_seconds": result.run["wall_seconds"],
    }
    atomic_write_json(out / "summary.json", to_jsonable(summary))
