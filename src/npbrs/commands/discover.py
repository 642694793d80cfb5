"""``npbrs discover``: experiment 4.4, options discovered by NPBRS in four-rooms."""

from __future__ import annotations

from npbrs.experiments.discover import Config
from npbrs.experiments.discover import run as run_experiment
from npbrs.skills import OptionsConfig

HELP = ("experiment 4.4: NPBRS skills from two four-rooms tasks become options "
        "(one-class SVMs); SMDP-Q with them vs Q-learning")

EPILOG = """\
The defaults are a small run (a few minutes on two CPU cores). The dissertation's scale:
  --demos 1000 --seeds 10, with NPBRS run to convergence, e.g. --chains 4 --warmup 100
  --samples 200 (check it with `npbrs diagnose DIR/segmentation`).
Writes DIR/results.json, DIR/library/ (the option library after task 2; load it with
npbrs.skills.OptionLibrary.load or draw it with `npbrs show-options`),
DIR/library_after_task_1/, DIR/segmentation/, fig4_9_segmented_trajectories.png,
fig4_10_options_after_task_2.png, options_after_task_1.png and steps_per_episode.png.
"""


def add_arguments(parser):
    import argparse

    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    defaults, options = Config(), OptionsConfig()
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--seeds", type=int, default=defaults.seeds,
                        help="learner seeds of the comparison (default %(default)s)")
    parser.add_argument("--seed", type=int, default=defaults.seed,
                        help="root seed (default %(default)s)")
    parser.add_argument("--demos", type=int, default=defaults.demos,
                        help="demonstrations per task (default %(default)s; paper: 1000)")
    parser.add_argument("--learn-episodes", type=int, default=defaults.learn_episodes,
                        help="Q-learning episodes that learn each task before it is "
                             "demonstrated (default %(default)s)")
    parser.add_argument("--chains", type=int, default=defaults.chains,
                        help="NPBRS chains (default %(default)s)")
    parser.add_argument("--samples", type=int, default=defaults.samples,
                        help="NPBRS sweeps kept per chain (default %(default)s)")
    parser.add_argument("--warmup", type=int, default=defaults.warmup,
                        help="NPBRS warmup sweeps per chain (default %(default)s)")
    parser.add_argument("--max-skills", type=int, default=defaults.max_skills,
                        help="NPBRS K_max (default %(default)s)")
    parser.add_argument("--episodes", type=int, default=defaults.episodes,
                        help="episodes per comparison run (default %(default)s)")
    parser.add_argument("--max-option-steps", type=int, default=defaults.max_option_steps,
                        help="an option runs at most this many steps (default %(default)s)")
    parser.add_argument("--nu", type=float, default=options.nu,
                        help="one-class SVM nu (default %(default)s, Cockcroft et al. 2020)")
    parser.add_argument("--rbf-gamma", type=float, default=options.rbf_gamma,
                        help="one-class SVM RBF gamma, per cell^2 (default %(default)s)")
    parser.add_argument("--min-segments", type=int, default=options.min_segments,
                        help="segments a skill needs to become an option (default %(default)s)")
    parser.add_argument("--min-segment-length", type=int, default=options.min_segment_length,
                        help="shorter segments are ignored (default %(default)s actions)")
    parser.add_argument("--initiation-reach", type=float, default=options.initiation_reach,
                        metavar="P",
                        help="also let an option be called wherever it reaches its "
                             "termination region within --max-option-steps with probability "
                             ">= P (default: off, the dissertation's initiation sets)")


def run(args) -> int:
    options = OptionsConfig(nu=args.nu, rbf_gamma=args.rbf_gamma,
                            min_segments=args.min_segments,
                            min_segment_length=args.min_segment_length,
                            initiation_reach=args.initiation_reach)
    config = Config(seeds=args.seeds, seed=args.seed, demos=args.demos,
                    learn_episodes=args.learn_episodes, chains=args.chains,
                    samples=args.samples, warmup=args.warmup, max_skills=args.max_skills,
                    episodes=args.episodes, max_option_steps=args.max_option_steps,
                    options=options)
    results = run_experiment(config, args.out, progress=True)
    for name, task in results["tasks"].items():
        arms = ", ".join(f"{arm} {task[arm]['mean_steps_first_10_episodes']:.1f}"
                         for arm in task if isinstance(task[arm], dict)
                         and "mean_steps_first_10_episodes" in task[arm])
        print(f"{name} {tuple(task['start'])} -> {tuple(task['goal'])}: mean steps over the "
              f"first {config.first_episodes} episodes: {arms}")
    for name, seg in results["segmentation"].items():
        print(f"NPBRS after {name}: {seg['num_skills']} skills, "
              f"{seg['mean_segments_per_new_trajectory']:.2f} segments per new trajectory")
    for option in results["options"]:
        cells = ", ".join(str(tuple(c)) for c in option["termination_cells"]) or "none"
        hallway = " (a hallway)" if option["terminates_in_hallway"] else ""
        print(f"option {option['index']} ({option['name']}): initiation {option['initiation_size']}"
              f" states, mean duration {option['mean_duration']:.1f}, terminates in "
              f"{cells}{hallway}")
    if not results["options"]:
        print("no option: no skill had enough segments (see skipped_skills in results.json)")
    print(f"wrote {args.out}/results.json, library/ and figures ({results['wall_seconds']:.1f} s)")
    return 0
