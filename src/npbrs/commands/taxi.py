"""``npbrs taxi``: Taxi's sub-tasks found by NPBRS in optimal demonstrations, as options."""

from __future__ import annotations

from functools import partial

from npbrs.commands.arguments import add_bounded, add_set_argument, apply_set, count, number, seed
from npbrs.envs.features import FEATURE_MAPS
from npbrs.experiments.taxi import Config
from npbrs.experiments.taxi import run as run_experiment
from npbrs.limits import (
    MAX_CHAINS,
    MAX_DEMOS,
    MAX_EPISODES,
    MAX_OPTION_STEPS,
    MAX_SEEDS,
    MAX_SKILLS,
    MAX_SWEEPS,
)

HELP = ("Taxi-v4: NPBRS on optimal demonstrations, switches at the pickup, skill purity, "
        "and SMDP Q-learning with the skills' options vs Q-learning")

EPILOG = """\
The defaults are the run the README reports (about 10 minutes on two CPU cores, most of
it NPBRS run until R-hat <= 1.05 or --max-sweeps). Writes DIR/results.json,
DIR/demonstrations.json (with each step's row, col, passenger, destination),
DIR/segmentation/ (`npbrs diagnose DIR/segmentation`), DIR/library/ (`npbrs show-options`),
skills.png, switches.png and learning.png.
"""


def add_arguments(parser):
    import argparse

    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    defaults = Config()
    parser.add_argument("--out", required=True, help="output folder")

    add = partial(add_bounded, parser)
    add("--demos", count(1, MAX_DEMOS), defaults.demos,
        "optimal demonstrations from random starts (default %(default)s)")
    add("--seed", seed(), defaults.seed, "root seed (default %(default)s)")
    parser.add_argument("--features", choices=FEATURE_MAPS, default=defaults.features,
                        help="the skills' reward features (default %(default)s: the taxi's "
                             "position only; see the README's Taxi section)")
    add("--chains", count(1, MAX_CHAINS), defaults.chains, "NPBRS chains (default %(default)s)")
    add("--warmup", count(0, MAX_SWEEPS), defaults.warmup,
        "NPBRS warmup sweeps per chain (default %(default)s)")
    add("--samples", count(1, MAX_SWEEPS), defaults.samples,
        "NPBRS sweeps kept per chain (default %(default)s)")
    add("--until-rhat", number(1.0, 2.0, low_open=True), defaults.until_rhat,
        "go on in blocks until R-hat of the log joint and K+ is at most R (default "
        "%(default)s)", metavar="R")
    add("--max-sweeps", count(1, MAX_SWEEPS), defaults.max_sweeps,
        "cap on sweeps per chain with --until-rhat (default %(default)s)")
    add("--max-skills", count(1, MAX_SKILLS), defaults.max_skills,
        "NPBRS K_max (default %(default)s)")
    add("--seeds", count(1, MAX_SEEDS), defaults.seeds,
        "learner seeds of the comparison (default %(default)s)")
    add("--episodes", count(1, MAX_EPISODES), defaults.episodes,
        "episodes per learning run (default %(default)s)")
    add("--max-option-steps", count(1, MAX_OPTION_STEPS), defaults.max_option_steps,
        "an option runs at most this many steps (default %(default)s)")
    add_set_argument(parser, defaults)


def run(args) -> int:
    config = apply_set(Config(demos=args.demos, seed=args.seed, features=args.features,
                    chains=args.chains, warmup=args.warmup, samples=args.samples,
                    until_rhat=args.until_rhat, max_sweeps=args.max_sweeps,
                    max_skills=args.max_skills, seeds=args.seeds, episodes=args.episodes,
                    max_option_steps=args.max_option_steps), args.set)
    results = run_experiment(config, args.out, progress=True)
    seg, tasks = results["segmentation"], results["subtasks"]
    switch = tasks["switch_at_pickup"]
    print(f"NPBRS: {seg['num_skills']} skills after {seg['sweeps_per_chain']} sweeps per chain; "
          f"R-hat log joint {_rhat(seg['rhat_log_joint'])}, K+ {_rhat(seg['rhat_num_skills'])}"
          f"{'' if seg['converged'] else f' (not converged: see {args.out}/segmentation)'}")
    print(f"switch within 1 step of the pickup: {switch['within']} of "
          f"{switch['demonstrations_with_pickup']} ({switch['fraction_within']:.1%}); purity "
          f"against the target {tasks['purity_target']:.3f}, against (phase, target) "
          f"{tasks['purity_phase_and_target']:.3f}")
    for skill in tasks["skills"]:
        print(f"  skill {skill['skill']}: {skill['actions']} actions, target {skill['target']} "
              f"({skill['target_share']:.0%})")
    learning = results["learning"]
    ttt = learning["options_vs_q_learning"]["time_to_threshold"]
    base = learning["q_learning_time_to_threshold"]
    jump = learning["options_vs_q_learning"]["jumpstart"]
    print(f"{results['options']['num_options']} options; samples to the threshold of "
          f"{learning['threshold_steps']:.1f} steps: {ttt['mean']:.0f} {_ci(ttt)} with them, "
          f"{base['mean']:.0f} {_ci(base)} with Q-learning; jumpstart {jump['mean']:+.1f} "
          f"{_ci(jump)}")
    print(f"wrote {args.out}/results.json and figures ({results['wall_seconds']:.1f} s)")
    return 0


def _rhat(value) -> str:
    return "undefined (a value that never changed)" if value is None else f"{value:.3f}"


def _ci(metric: dict) -> str:
    low, high = metric["ci95"]
    text = f"[{low:.0f}, {high:.0f}]" if abs(high) >= 100 else f"[{low:.1f}, {high:.1f}]"
    if metric.get("lower_bound"):
        text += " (a lower bound: some seeds never reached the threshold)"
    return text
