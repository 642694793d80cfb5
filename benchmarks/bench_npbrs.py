"""NPBRS sampler speed, side by side with a baseline commit, and seconds to convergence.

Two problems:
- ``curriculum``: curriculum scale on code-game-world, 1000 trajectories of 60 steps of 3
  goal skills (switch probability 0.02), K_max 10 (the default `NPBRSConfig`);
- ``paper``: the NPBRS paper's recovery protocol on four-rooms, 3 skills with distinct
  rewards, 16 trajectories of 128 steps, switch probability 0.02.

Speed (the default): setup (birth pool and global skill fit), compile and sweep seconds of
``--chains`` vectorized chains (`npbrs.bphmm.chains.run_chains`, what `segment()` runs), and
the seconds per sweep of each move (each move compiled alone, vmapped over the chains, on
the chains' state after the timed sweeps). Each measurement runs in a fresh process; with
``--baseline REF`` the same measurement runs on the code of the git commit REF, checked out
into a temporary ``git worktree`` and imported from there, in the same invocation, and the
last line is the ratio:

    curriculum: X chain-sweeps/s vs Y at REF (Zx)

Convergence (``--convergence``): for each of ``--data-seeds``, `npbrs segment`'s run on
that data set (its defaults, or ``--until-rhat``), and the seconds after compilation until
R-hat <= 1.05 and bulk ESS >= ``--min-ess`` (100) on the log joint and on K+ (blocks of
``--block`` sweeps after ``--warmup``; R-hat alone can pass on the first 25 draws by chance;
the paper problem's reference point: the NPBRS paper ran 10 chains of 40 minutes).

    python benchmarks/bench_npbrs.py --problem curriculum --chains 4 --baseline de6c2ed
    python benchmarks/bench_npbrs.py --problem paper --convergence --data-seeds 0 1 2 3 4
    python benchmarks/bench_npbrs.py --problem paper --convergence --data-seeds 0 1 2 3 4 \
        --split-merge 4 --max-skills 16 --start per-trajectory
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------------------
# Worker side: runs in its own process, with the package of the code under test imported.


def _problem(name: str, seed: int):
    import jax

    from npbrs.bphmm.synthetic import goal_rewards, synthetic_demonstrations
    from npbrs.envs import free_running_mdp, make_code_game_world, make_four_rooms

    if name == "paper":
        domain = make_four_rooms()
        goals = [domain.encode(c) for c in ((1, 1), (11, 11), (1, 11))]
        n, t = 16, 128
    else:
        domain = make_code_game_world()
        goals = [
            domain.encode((1, 1, 0, 0, 0, 0, 0, 0, 0)),
            domain.encode((11, 11, 0, 0, 0, 0, 1, 1, 1)),
            domain.encode((1, 11, 0, 0, 0, 0, 0, 0, 0)),
        ]
        n, t = 1000, 60
    mdp = free_running_mdp(domain)
    rewards = goal_rewards(domain.num_states, goals, 5.0)
    demos = synthetic_demonstrations(jax.random.key(seed), mdp, rewards, n, t, 0.02)
    return domain, mdp, _ready(demos)  # generated before anything is timed


def _overrides(args) -> dict:
    """Settings away from `NPBRSConfig`'s defaults (only those given, so that a baseline
    commit that predates a setting still runs without it)."""
    overrides = {"split_merge_per_sweep": args.split_merge} if args.split_merge else {}
    if args.max_skills:
        overrides["max_skills"] = args.max_skills
    return overrides


def _ready(tree):
    import jax

    jax.block_until_ready(tree)
    return tree


def _move_breakdown(states, data, config, repeats: int) -> dict:
    """Seconds per (vectorized) sweep of each move, each compiled alone."""
    import jax

    import npbrs.bphmm.moves as moves

    statistics = None
    try:  # the sufficient statistics some moves share (absent in older code)
        from npbrs.bphmm.likelihood import sweep_statistics

        statistics = jax.jit(jax.vmap(sweep_statistics, in_axes=(0, None)))(states, data)
    except ImportError:
        sweep_statistics = None
    groups = {
        "modes (FFBS)": ["sample_modes"],
        "transition weights": ["sample_transition_weights"],
        "flips": ["shared_feature_flips"],
        "birth/death": ["birth_death"],
        "rewards": ["update_rewards"],
        "hyperparameters": ["update_mass", "update_alpha", "update_kappa"],
    }
    if getattr(config, "split_merge_per_sweep", 0):
        groups["split-merge"] = ["split_merge"]
    keys = jax.random.split(jax.random.key(7), states.features.shape[0])
    out = {}
    for group, names in groups.items():
        seconds = 0.0
        for name in names:
            move = getattr(moves, name)
            shares = statistics is not None and "statistics" in inspect.signature(move).parameters

            def run(key, state, stats, data, move=move, shares=shares):
                if shares:
                    return move(key, state, data, config, stats)[0]
                return move(key, state, data, config)[0]

            function = jax.jit(jax.vmap(run, in_axes=(0, 0, 0, None)))
            _ready(function(keys, states, statistics, data))
            times = []
            for _ in range(repeats):
                start = time.perf_counter()
                _ready(function(keys, states, statistics, data))
                times.append(time.perf_counter() - start)
            seconds += sorted(times)[len(times) // 2]
        out[group] = seconds
    if sweep_statistics is not None:
        function = jax.jit(jax.vmap(sweep_statistics, in_axes=(0, None)))
        _ready(function(states, data))
        start = time.perf_counter()
        _ready(function(states, data))
        out["statistics"] = time.perf_counter() - start
    return out


def speed_worker(args) -> dict:
    import jax

    import npbrs
    from npbrs.bphmm import NPBRSConfig, NPBRSKernel, initial_state, prepare_data
    from npbrs.bphmm.chains import init_chains, run_chains

    domain, mdp, demos = _problem(args.problem, args.seed)
    config = NPBRSConfig(**_overrides(args))
    start = time.perf_counter()
    data = prepare_data(jax.random.key(1), demos.trajectories, mdp, domain.features, config)
    init = _ready(initial_state(jax.random.key(2), data, config))
    setup = time.perf_counter() - start
    kernel = NPBRSKernel(data, config, init_state=init, record_latents=False)
    states = init_chains(kernel, jax.random.key(args.seed), args.chains, 0)
    start = time.perf_counter()
    run = run_chains(kernel, states, 1, block_size=args.block)
    _ready(run.states)
    compile_seconds = time.perf_counter() - start
    run = run_chains(kernel, run.states, args.warm_sweeps, block_size=args.block)  # past the start
    rates = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        run = run_chains(kernel, run.states, args.sweeps, block_size=args.block)
        _ready(run.states)
        rates.append(args.chains * args.sweeps / (time.perf_counter() - start))
    result = {
        "npbrs": str(Path(npbrs.__file__).resolve().parent),
        "setup_seconds": setup,
        "compile_seconds": compile_seconds,
        "chain_sweeps_per_second": sorted(rates)[len(rates) // 2],
        "num_skills": [int(k) for k in run.draws["num_skills"][:, -1]],
    }
    if args.breakdown:
        result["move_seconds"] = _move_breakdown(run.states.chain, data, config, args.repeats)
    return result


def convergence_worker(args) -> dict:
    import arviz as az
    import jax
    import numpy as np

    from npbrs.bphmm import NPBRSConfig, NPBRSKernel, initial_state, prepare_data
    from npbrs.bphmm.chains import init_chains, run_chains

    def rhat(draws):
        return float(az.rhat(az.convert_to_dataset(np.asarray(draws, float))).to_array().max())

    def ess(draws):  # a value constant over every draw: as many effective draws as draws
        if draws.min() == draws.max():
            return float(draws.size)
        return float(
            az.ess(az.convert_to_dataset(np.asarray(draws, float)), method="bulk").to_array().min()
        )

    out = []
    for seed in args.data_seeds:
        domain, mdp, demos = _problem(args.problem, seed)
        config = NPBRSConfig(**_overrides(args))
        data = prepare_data(jax.random.key(1), demos.trajectories, mdp, domain.features, config)
        start_state = {}
        if args.start == "per-trajectory":  # every trajectory on its own skill
            from npbrs.bphmm.data import own_skills

            start_state = own_skills(jax.random.key(3), data, config)
        kernel = NPBRSKernel(
            data,
            config,
            init_state=initial_state(jax.random.key(2), data, config, **start_state),
            record_latents=False,
        )
        states = init_chains(kernel, jax.random.key(seed), args.chains, args.warmup)
        start = time.perf_counter()
        _ready(run_chains(kernel, states, 1, block_size=args.block).states)
        compile_seconds = time.perf_counter() - start
        start = time.perf_counter()
        states = run_chains(
            kernel, states, args.warmup, block_size=args.block, keep_draws=False
        ).states
        log_joint, num_skills = [], []
        while True:
            run = run_chains(kernel, states, args.block, block_size=args.block)
            states = run.states
            log_joint.append(run.draws["log_joint"])
            num_skills.append(run.draws["num_skills"])
            elapsed = time.perf_counter() - start
            lj, ks = np.concatenate(log_joint, 1), np.concatenate(num_skills, 1)
            r_lj = rhat(lj)
            r_k = 1.0 if ks.min() == ks.max() else rhat(ks)  # constant across all draws
            e_lj, e_k = ess(lj), ess(ks)
            done = r_lj <= 1.05 and r_k <= 1.05 and min(e_lj, e_k) >= args.min_ess
            if done or elapsed > args.max_seconds:
                break
        out.append(
            {
                "data_seed": seed,
                "seconds": elapsed,
                "compile_seconds": compile_seconds,
                "draws_per_chain": int(lj.shape[1]),
                "rhat_log_joint": r_lj,
                "rhat_num_skills": r_k,
                "ess_log_joint": e_lj,
                "ess_num_skills": e_k,
                "converged": bool(done),
                "num_skills_mean": float(ks.mean()),
            }
        )
    return {"convergence": out}


# ------------------------------------------------------------------------------------------
# Driver side.


def _worker_command(args, source: Path) -> list[str]:
    command = [
        sys.executable,
        __file__,
        "--worker",
        str(source),
        "--problem",
        args.problem,
        "--chains",
        str(args.chains),
        "--sweeps",
        str(args.sweeps),
        "--warm-sweeps",
        str(args.warm_sweeps),
        "--repeats",
        str(args.repeats),
        "--block",
        str(args.block),
        "--seed",
        str(args.seed),
        "--split-merge",
        str(args.split_merge),
    ]
    if args.max_skills:  # only when given, so that older baselines still run
        command += ["--max-skills", str(args.max_skills)]
    if args.start != "global":
        command += ["--start", args.start]
    if not args.breakdown:
        command.append("--no-breakdown")
    if args.convergence:
        command += [
            "--convergence",
            "--warmup",
            str(args.warmup),
            "--max-seconds",
            str(args.max_seconds),
            "--min-ess",
            str(args.min_ess),
            "--data-seeds",
            *map(str, args.data_seeds),
        ]
    return command


def _measure(args, source: Path, label: str) -> dict:
    print(f"[{label}] measuring in a fresh process ({source}) ...", flush=True)
    environment = dict(os.environ, JAX_PLATFORMS="cpu")
    completed = subprocess.run(
        _worker_command(args, source), capture_output=True, text=True, env=environment
    )
    if completed.returncode != 0:
        sys.stderr.write(completed.stderr[-4000:])
        raise SystemExit(f"the {label} measurement failed (exit {completed.returncode})")
    return json.loads(completed.stdout.strip().splitlines()[-1])


def _report(label: str, result: dict, chains: int, min_ess: float) -> None:
    if "convergence" in result:
        for row in result["convergence"]:
            print(
                f"[{label}] data seed {row['data_seed']}: "
                + (
                    f"R-hat <= 1.05 and bulk ESS >= {min_ess:g} on log joint and K+"
                    if row["converged"]
                    else "not converged"
                )
                + f" after {row['seconds']:.1f} s ({row['draws_per_chain']} draws per chain "
                f"after the warmup; R-hat log joint {row['rhat_log_joint']:.3f}, K+ "
                f"{row['rhat_num_skills']:.3f}; ESS "
                f"{row.get('ess_log_joint', float('nan')):.0f}, "
                f"{row.get('ess_num_skills', float('nan')):.0f}; compile "
                f"{row['compile_seconds']:.1f} s)"
            )
        return
    print(
        f"[{label}] setup {result['setup_seconds']:.1f} s, compile "
        f"{result['compile_seconds']:.1f} s, {result['chain_sweeps_per_second']:.2f} "
        f"chain-sweeps/s ({chains} chains; K+ at the end {result['num_skills']})"
    )
    moves = result.get("move_seconds")
    if moves:
        total = sum(moves.values())
        parts = ", ".join(
            f"{name} {1000 * seconds / chains:.1f}" for name, seconds in moves.items()
        )
        print(
            f"[{label}] ms per chain-sweep by move (compiled alone): {parts} "
            f"(sum {1000 * total / chains:.1f})"
        )


def _worktree(ref: str) -> tuple[Path, Path]:
    directory = Path(tempfile.mkdtemp(prefix="npbrs-baseline-"))
    tree = directory / "tree"
    subprocess.run(
        ["git", "-C", str(REPOSITORY), "worktree", "add", "--detach", str(tree), ref],
        check=True,
        capture_output=True,
    )
    return directory, tree


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--problem", choices=("paper", "curriculum"), default="curriculum")
    parser.add_argument("--chains", type=int, default=4)
    parser.add_argument("--sweeps", type=int, default=20, help="timed sweeps per repeat")
    parser.add_argument(
        "--warm-sweeps",
        type=int,
        default=5,
        help="sweeps after compiling, before timing (leave the start state)",
    )
    parser.add_argument("--repeats", type=int, default=3, help="median of this many timings")
    parser.add_argument("--block", type=int, default=25, help="sweeps per compiled call")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--baseline", metavar="REF", help="also measure git commit REF")
    parser.add_argument(
        "--no-breakdown", dest="breakdown", action="store_false", help="skip the per-move timings"
    )
    parser.add_argument(
        "--convergence", action="store_true", help="seconds to R-hat <= 1.05 instead of sweep speed"
    )
    parser.add_argument("--data-seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--warmup", type=int, default=100)
    parser.add_argument("--max-seconds", type=float, default=300.0)
    parser.add_argument(
        "--min-ess",
        type=float,
        default=100.0,
        help="converged also needs this bulk ESS of both (0: R-hat only)",
    )
    parser.add_argument(
        "--split-merge",
        type=int,
        default=0,
        metavar="N",
        help="split-or-merge proposals per sweep (default 0: the move off)",
    )
    parser.add_argument(
        "--max-skills", type=int, default=None, metavar="K", help="K_max (default: NPBRSConfig's)"
    )
    parser.add_argument(
        "--start",
        choices=("global", "per-trajectory"),
        default="global",
        help="--convergence: where the chains start (per-trajectory: every "
        "trajectory on its own skill; needs --max-skills >= the "
        "trajectories)",
    )
    parser.add_argument("--worker", metavar="SRC", help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.worker:  # measure the package under SRC and print one JSON line
        sys.path.insert(0, args.worker)
        import npbrs

        if Path(npbrs.__file__).resolve().parent != Path(args.worker).resolve() / "npbrs":
            raise SystemExit(f"imported npbrs from {npbrs.__file__}, not from {args.worker}")
        worker = convergence_worker if args.convergence else speed_worker
        print(json.dumps(worker(args)))
        return

    sys.stdout.reconfigure(line_buffering=True)
    current = _measure(args, REPOSITORY / "src", "this tree")
    _report("this tree", current, args.chains, args.min_ess)
    if args.baseline is None:
        return
    directory, tree = _worktree(args.baseline)
    try:
        baseline = _measure(args, tree / "src", args.baseline)
    finally:
        subprocess.run(
            ["git", "-C", str(REPOSITORY), "worktree", "remove", "--force", str(tree)],
            capture_output=True,
        )
        subprocess.run(["rm", "-rf", str(directory)])
    _report(args.baseline, baseline, args.chains, args.min_ess)
    if args.convergence:
        return
    x, y = current["chain_sweeps_per_second"], baseline["chain_sweeps_per_second"]
    print(f"{args.problem}: {x:.2f} chain-sweeps/s vs {y:.2f} at {args.baseline} ({x / y:.1f}x)")


if __name__ == "__main__":
    main()
