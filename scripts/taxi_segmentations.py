"""What each candidate segmentation of Taxi's demonstrations explains, per reward family.

Why does NPBRS not split fetch from deliver (issue 17's purity against phase and target)?
This script measures the answer. It takes the optimal Taxi
demonstrations of `npbrs taxi` (same seed, same episodes) and four segmentations known
from the states, fits each segment label's skill reward by MaxEnt IRL to the MAP, with
NPBRS's emission settings (its soft value iteration and N(0, sigma^2) reward prior), and
prints the log-likelihood of all actions under each labelling and reward family:

- ``one``: a single skill for everything (no switch);
- ``destination``: one skill per episode destination, the whole episode (no switch);
- ``target``: Navigate(t), one skill per landmark, fetch-to-t and deliver-to-t together
  (a switch at the pickup);
- ``phase-target``: one skill per (phase, target), fetch-to-t apart from deliver-to-t
  (the same switch at the pickup, four more skills).

The families are `npbrs.envs.features`' ``states``, ``cells`` and ``variables``, and one
built here for the question, ``cells-x-riding``: one-hot over (the taxi's cell, whether
the passenger rides), 50 features, under which fetch-to-t and deliver-to-t can differ.

A labelling is worth its extra skills or switches only when its likelihood gain exceeds
their prior cost (the beta-process HMM's; a switch in a demonstration of about a dozen
steps costs 4.3-5.4 nats, docs/results-log.md). The output is a Markdown table, and JSON
with ``--json FILE``. On ``cells-x-riding``, then: ``--starts SWEEPS`` runs 4 chains from
NPBRS's start and from each labelling (its skills, segments and MAP rewards) side by
side, to see where the model's log joint settles; ``--sample SWEEPS`` runs NPBRS as
`npbrs taxi` does (its settings, at most SWEEPS per chain) and scores the chosen
segmentation as `npbrs taxi` scores its own.

    python scripts/taxi_segmentations.py                 # 300 demonstrations, 1.5 min
    python scripts/taxi_segmentations.py --starts 300    # and the starts, 4 min in all
    python scripts/taxi_segmentations.py --sample 4000 --split-merge 4 --max-skills 12
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.bphmm.data import initial_state, prepare_data
from npbrs.bphmm.run import RunSettings, best_state
from npbrs.bphmm.run import sample as sample_chains
from npbrs.bphmm.segment import SegmentProblem, segment
from npbrs.bphmm.state import MAX_SPLIT_MERGE, NPBRSConfig
from npbrs.commands.arguments import count, seed
from npbrs.envs import free_running_mdp
from npbrs.envs.expert import roll_out
from npbrs.envs.features import reward_features
from npbrs.envs.toy_text import gymnasium_model
from npbrs.errors import InputError
from npbrs.experiments.taxi import (
    ENV,
    IN_TAXI,
    LANDMARKS,
    Config,
    purity,
    score_segmentation,
    subtask_labels,
)
from npbrs.io import atomic_write_json, run_metadata
from npbrs.irl.maxent import MaxEntConfig, maxent_irl
from npbrs.limits import MAX_DEMOS, MAX_SKILLS, MAX_SWEEPS
from npbrs.rl.trajectories import trajectories_from_lists

#: Gradient steps allowed per fit (a fit that needs more is flagged in the table).
MAX_ITERATIONS = 20_000
LABELLINGS = ("one", "destination", "target", "phase-target")
FAMILIES = ("states", "cells", "variables", "cells-x-riding")


def cells_x_riding(state_table: np.ndarray) -> np.ndarray:
    """float32[S, 50]: one-hot over (row, col, the passenger rides)."""
    row, col, passenger = state_table[:, 0], state_table[:, 1], state_table[:, 2]
    index = (row * 5 + col) * 2 + (passenger == IN_TAXI)
    return np.eye(50, dtype=np.float32)[index]


def labellings(state_table, states, lengths) -> dict[str, np.ndarray]:
    """Segment labels int[N, T] (-1 in the padding) of each segmentation in `LABELLINGS`."""
    phase, target = subtask_labels(state_table, states, lengths)
    real = phase >= 0
    destination = state_table[states[:, 0], 3][:, None].repeat(phase.shape[1], axis=1)
    return {
        "one": np.where(real, 0, -1),
        "destination": np.where(real, destination, -1),
        "target": target,
        "phase-target": np.where(real, phase * len(LANDMARKS) + target, -1),
    }


def switches(labels: np.ndarray) -> int:
    """Label changes between consecutive actions, over all demonstrations."""
    both = (labels[:, 1:] >= 0) & (labels[:, :-1] >= 0)
    return int(np.sum(both & (labels[:, 1:] != labels[:, :-1])))


def fit(mdp, features, trajectories, labels, config: MaxEntConfig) -> dict:
    """MAP rewards of each label's steps; the summed log-likelihood of all actions."""
    ids = np.unique(labels[labels >= 0])
    masks = np.stack([labels == k for k in ids]).astype(np.float32)  # [K, N, T]
    result = maxent_irl(mdp, jnp.asarray(features), trajectories, config, step_weights=masks)
    return {
        "skills": int(ids.size),
        "log_likelihood": float(np.sum(result.log_likelihood)),
        "all_converged": bool(np.all(result.converged)),
        "max_iterations_used": int(np.max(result.iterations)),
        "weights": np.asarray(result.weights),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    # bounded as the package's commands are: a bad value is one line and exit 2
    demos, sweeps, skills = count(1, MAX_DEMOS), count(1, MAX_SWEEPS), count(1, MAX_SKILLS)
    parser.add_argument("--demos", type=demos, default=Config().demos)
    parser.add_argument("--seed", type=seed(), default=Config().seed)
    parser.add_argument("--json", help="also write the numbers here")
    parser.add_argument("--sample", type=sweeps, metavar="SWEEPS", help="then run NPBRS")
    parser.add_argument(
        "--starts",
        type=sweeps,
        metavar="SWEEPS",
        help="then SWEEPS sweeps of NPBRS on cells-x-riding from NPBRS's start and from "
        "each labelling (its MAP rewards), side by side",
    )
    parser.add_argument(
        "--split-merge", type=count(0, MAX_SPLIT_MERGE), default=Config().npbrs.split_merge
    )
    parser.add_argument("--max-skills", type=skills, default=Config().npbrs.max_skills)
    args = parser.parse_args()
    try:
        measure(args)
    except InputError as err:  # e.g. --sample fewer than npbrs taxi's warmup + samples
        parser.exit(2, f"{parser.prog}: error: {err}\n")


def measure(args: argparse.Namespace) -> None:
    """The fits, then the runs ``args`` asks for; the table printed, the JSON written."""
    started = time.perf_counter()
    if args.sample is not None:
        sample_settings(args)  # refused before minutes of fits

    model = gymnasium_model(ENV)
    domain = model.domain
    rollouts = roll_out(model, 0.0, args.demos, args.seed, Config().discount_expert)
    trajectories = trajectories_from_lists(rollouts.states, rollouts.actions)
    states, lengths = np.asarray(trajectories.states), np.asarray(trajectories.lengths)
    table = domain.state_table
    emission = NPBRSConfig()
    # the sampler's "map" step (constant step size), run until the gradient is flat
    config = replace(emission.map_config(), tolerance=1e-3, max_iterations=MAX_ITERATIONS)
    mdp = free_running_mdp(domain)
    features = {name: reward_features(domain, name) for name in FAMILIES[:-1]}
    features["cells-x-riding"] = cells_x_riding(table)

    labels = labellings(table, states, lengths)
    rows = {}
    for family, phi in features.items():
        for name, z in labels.items():
            rows[(family, name)] = {
                **fit(mdp, phi, trajectories, z, config),
                "switches": switches(z),
            }
    actions = int(lengths.sum())
    print(
        f"{args.demos} optimal demonstrations ({actions} actions), MAP fits "
        f"(discount {emission.soft_vi.discount}, prior sigma {emission.reward_prior_std}):\n"
    )
    print(
        "| features | segmentation | skills | switches | log-likelihood | "
        "gain over target, per demonstration |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for (family, name), row in rows.items():
        gain = (row["log_likelihood"] - rows[(family, "target")]["log_likelihood"]) / args.demos
        flag = "" if row["all_converged"] else " (a fit hit its iteration cap)"
        print(
            f"| {family} | {name} | {row['skills']} | {row['switches']} | "
            f"{row['log_likelihood']:.1f}{flag} | {gain:+.3f} |"
        )
    sampled = None if args.sample is None else sample(args, trajectories, domain, features)
    starts = None
    if args.starts is not None:
        family = "cells-x-riding"
        weights = {name: rows[(family, name)]["weights"] for name in labels}
        starts = compare_starts(args, trajectories, domain, features[family], labels, weights)
    if args.json:
        atomic_write_json(
            args.json,
            {
                **run_metadata(vars(args), args.seed, time.perf_counter() - started),
                "actions": actions,
                "fits": [
                    {
                        "features": f,
                        "segmentation": n,
                        **{k: v for k, v in r.items() if k != "weights"},
                    }
                    for (f, n), r in rows.items()
                ],
                "npbrs": sampled,
                "starts": starts,
            },
        )


def compare_starts(args, trajectories, domain, phi, labels, weights) -> dict:
    """4 chains of ``args.starts`` sweeps from NPBRS's start (one global skill) and from
    each labelling (its skills, segments and MAP rewards; the other slots prior draws), on
    the same data and model: the log joint they settle at, K+ and the purities."""
    config = replace(Config().npbrs, split_merge=args.split_merge, max_skills=args.max_skills)
    model = config.model()
    key_data, key_init, key_run = jax.random.split(jax.random.key(args.seed), 3)
    data = prepare_data(key_data, trajectories, free_running_mdp(domain), jnp.asarray(phi), model)
    run = RunSettings(
        num_chains=config.chains, num_samples=args.starts, num_warmup=0, seed=args.seed
    )
    lengths = np.asarray(trajectories.lengths)
    n, k = len(lengths), model.max_skills
    # the slots no labelling fills: prior draws, the same for every labelling
    prior = model.reward_prior_std * np.random.default_rng(args.seed).normal(size=(k, phi.shape[1]))
    inits = {"global": initial_state(key_init, data, model)}
    for name, z in labels.items():
        ids = np.unique(z[z >= 0])
        if ids.size > k:
            continue
        slot = np.searchsorted(ids, np.where(z >= 0, z, ids[0]))
        modes = np.where(z >= 0, slot, -1).astype(np.int32)
        used = np.zeros((n, k), bool)
        for i in range(n):
            used[i, np.unique(modes[i, : lengths[i]])] = True
        w = prior.copy()
        w[: ids.size] = weights[name]
        inits[name] = initial_state(
            key_init, data, model, features=used, modes=modes, reward_weights=w
        )
    out = {}
    print(f"\n{config.chains} chains x {args.starts} sweeps on cells-x-riding from each start:\n")
    print(
        "| start | log joint at the start | log joint, last half (chain means) | "
        "K+ at the end | purity target | purity phase and target |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for name, init in inits.items():
        sampling = sample_chains(data, model, init, None, key_run, run, model.max_skills)
        joint = np.asarray(sampling.chains.draws["log_joint"])
        skills = np.asarray(sampling.chains.draws["num_skills"])[:, -1]
        best = best_state(sampling.chains.states)[0]
        modes = np.asarray(best.modes)
        row = {
            "log_joint_start": float(init.log_joint),
            "log_joint_last_half": joint[:, joint.shape[1] // 2 :].mean(axis=1).tolist(),
            "num_skills_end": skills.tolist(),
            "purity_target": purity(modes, labels["target"], lengths)["purity"],
            "purity_phase_and_target": purity(modes, labels["phase-target"], lengths)["purity"],
        }
        out[name] = row
        print(
            f"| {name} | {row['log_joint_start']:.0f} | "
            f"{', '.join(f'{v:.0f}' for v in row['log_joint_last_half'])} | "
            f"{', '.join(map(str, row['num_skills_end']))} | {row['purity_target']:.3f} | "
            f"{row['purity_phase_and_target']:.3f} |"
        )
    return out


def sample_settings(args: argparse.Namespace):
    """`npbrs taxi`'s NPBRS run with ``--sample`` as its cap (InputError when invalid)."""
    return replace(
        Config().npbrs,
        max_sweeps=args.sample,
        split_merge=args.split_merge,
        max_skills=args.max_skills,
    )


def sample(args, trajectories, domain, features) -> dict:
    """NPBRS on ``cells-x-riding`` from `npbrs taxi`'s settings; its chosen segmentation's
    scores (`score_segmentation`) and convergence."""
    run = sample_settings(args)
    problem = SegmentProblem(
        trajectories, free_running_mdp(domain), jnp.asarray(features["cells-x-riding"])
    )
    result = segment(problem, run.model(), run.settings(args.seed, progress_bar=True))
    states, lengths = np.asarray(trajectories.states), np.asarray(trajectories.lengths)
    scores = score_segmentation(result, domain.state_table, states, lengths)
    out = {  # the run's own diagnostics, as `npbrs taxi` records them
        "num_skills": result.num_skills,
        "sweeps_per_chain": result.run["num_warmup"] + result.run["num_samples"],
        **{k: result.run[k] for k in ("converged", "rhat_log_joint", "rhat_num_skills")},
        **{k: v for k, v in scores.items() if k != "skills"},
    }
    switch = scores["switch_at_pickup"]
    print(
        f"\nNPBRS on cells-x-riding ({run.chains} chains, split-merge {run.split_merge}, "
        f"K_max {run.max_skills}): K+ {out['num_skills']} after {out['sweeps_per_chain']} "
        f"sweeps per chain, R-hat {out['rhat_log_joint']:.3f} (log joint) "
        f"{out['rhat_num_skills']:.3f} (K+), converged {out['converged']}; switch within 1 "
        f"step of the pickup {switch['within']} of {switch['demonstrations_with_pickup']}; "
        f"purity {scores['purity_target']:.3f} (target), "
        f"{scores['purity_phase_and_target']:.3f} (phase and target)"
    )
    return out


if __name__ == "__main__":
    main()
