"""Merging options that duplicate one another: the same behaviour from the same initiation set.

Two options are duplicates when their initiation sets are equal and their policies agree on
every state the merged option can act in: the initiation states and every state reachable
from them through the MDP under the (shared) policy without certainly terminating, that is
where max(beta_1, beta_2) < 1. Comparing the policies on the initiation set alone is not
enough: options fitted on segment start states often share their only initiation state and
first step yet go to different places. Off those states the policies may still differ; the
first option's is kept. The merged option keeps the first one's place, initiation set and
policy, and terminates wherever either would: beta = max(beta_1, beta_2), the union of the
two termination regions. Its provenance lists the merged options and adds up their segment
counts.
"""

from __future__ import annotations

import numpy as np

from npbrs.envs.tabular import TabularMDP
from npbrs.rl.options import Options
from npbrs.skills.library import OptionLibrary

__all__ = ["duplicate_groups", "merge_duplicates", "same_behaviour"]


def same_behaviour(options: Options, mdp: TabularMDP, first: int, other: int) -> bool:
    """Whether options ``first`` and ``other`` have equal initiation sets and act alike on
    every state their merge can reach (see the module docstring)."""
    initiation = np.asarray(options.initiation)
    if not np.array_equal(initiation[first], initiation[other]):
        return False
    policy = np.asarray(options.policy)
    continues = (np.maximum(*np.asarray(options.termination)[[first, other]]) < 1.0) & ~np.asarray(
        mdp.terminal
    )
    next_states, next_probs = np.asarray(mdp.next_states), np.asarray(mdp.next_probs)
    seen = initiation[first].copy()
    frontier = np.flatnonzero(seen)
    while frontier.size:
        if np.any(policy[first, frontier] != policy[other, frontier]):
            return False
        actions = policy[first, frontier]
        reached = next_states[frontier, actions][next_probs[frontier, actions] > 0]
        reached = np.unique(reached[continues[reached] & ~seen[reached]])
        seen[reached] = True
        frontier = reached
    return True


def duplicate_groups(options: Options, mdp: TabularMDP) -> list[list[int]]:
    """Groups of duplicate options (each group in library order; singletons included)."""
    groups: list[list[int]] = []
    for k in range(np.asarray(options.initiation).shape[0]):
        for group in groups:
            if same_behaviour(options, mdp, group[0], k):
                group.append(k)
                break
        else:
            groups.append([k])
    return groups


def _merged_provenance(records: list[dict]) -> dict:
    merged = dict(records[0])
    if len(records) == 1:
        return merged
    merged["merged_from"] = [r.get("name", "") for r in records]
    if all("skills" in r for r in records):
        merged["skills"] = [s for r in records for s in r["skills"]]
    if all("num_segments" in r for r in records):
        merged["num_segments"] = int(sum(r["num_segments"] for r in records))
    if all("segments_per_task" in r for r in records):
        per_task: dict = {}
        for r in records:
            for task, count in r["segments_per_task"].items():
                per_task[task] = per_task.get(task, 0) + int(count)
        merged["segments_per_task"] = per_task
        merged["tasks"] = [t for t, c in per_task.items() if c > 0]
    return merged


def merge_duplicates(library: OptionLibrary, mdp: TabularMDP) -> tuple[OptionLibrary, list[dict]]:
    """The library with duplicates merged, and a record of each merge ({kept, merged})."""
    groups = duplicate_groups(library.options, mdp)
    if all(len(g) == 1 for g in groups):
        return library, []
    initiation, policy, termination = (np.asarray(a) for a in library.options)
    records = []
    for group in groups:
        if len(group) > 1:
            records.append(
                {"kept": library.names[group[0]], "merged": [library.names[k] for k in group[1:]]}
            )
    first = [g[0] for g in groups]
    merged = OptionLibrary(
        Options(
            initiation[first], policy[first], np.stack([termination[g].max(axis=0) for g in groups])
        ),
        tuple(_merged_provenance([library.provenance[k] for k in g]) for g in groups),
        library.num_actions,
        library.domain,
        library.settings,
    )
    return merged, records
