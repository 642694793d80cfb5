"""What each candidate segmentation of Taxi's demonstrations explains, per reward family.

Why does NPBRS not split fetch from deliver (issue 17's purity against phase and target)?
This script measures the likelihood side of the answer. It takes the optimal Taxi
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
with ``--json FILE``.

    python scripts/taxi_segmentations.py                 # 300 demonstrations, about 2 min
    python scripts/taxi_segmentations.py --demos 100 --json /tmp/taxi_segmentations.json
"""

from __future__ import annotations

import argparse
import time

import jax.numpy as jnp
import numpy as np

from npbrs.bphmm.state import NPBRSConfig
from npbrs.envs import free_running_mdp
from npbrs.envs.expert import roll_out
from npbrs.envs.features import reward_features
from npbrs.envs.toy_text import gymnasium_model
from npbrs.experiments.taxi import ENV, IN_TAXI, Config, subtask_labels
from npbrs.io import atomic_write_json, run_metadata
from npbrs.irl.maxent import MaxEntConfig, maxent_irl
from npbrs.rl.trajectories import trajectories_from_lists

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
        "phase-target": np.where(real, phase * 4 + target, -1),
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
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--demos", type=int, default=Config().demos)
    parser.add_argument("--seed", type=int, default=Config().seed)
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args()
    started = time.perf_counter()

    model = gymnasium_model(ENV)
    domain = model.domain
    rollouts = roll_out(model, 0.0, args.demos, args.seed, Config().discount_expert)
    trajectories = trajectories_from_lists(rollouts.states, rollouts.actions)
    states, lengths = np.asarray(trajectories.states), np.asarray(trajectories.lengths)
    table = domain.state_table
    emission = NPBRSConfig()
    config = MaxEntConfig(soft_vi=emission.soft_vi, prior_std=emission.reward_prior_std)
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
    if args.json:
        atomic_write_json(
            args.json,
            {
                **run_metadata(vars(args), args.seed, time.perf_counter() - started),
                "actions": actions,
                "fits": [{"features": f, "segmentation": n, **r} for (f, n), r in rows.items()],
            },
        )


if __name__ == "__main__":
    main()
