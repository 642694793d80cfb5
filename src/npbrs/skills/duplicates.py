"""Merging options that duplicate one another: the same policy over the same initiation set.

Two options are duplicates when their initiation sets are equal and their policies agree on
every state of it; called anywhere they may be called, they start the same way. (Off the
initiation set their policies may still differ; the first option's is kept.) The merged
option keeps the first one's place, initiation set and policy, and terminates wherever
either would: beta = max(beta_1, beta_2), the union of the two termination regions. Its
provenance lists the merged options and adds up their segment counts.
"""

from __future__ import annotations

import numpy as np

from npbrs.rl.options import Options
from npbrs.skills.library import OptionLibrary

__all__ = ["duplicate_groups", "merge_duplicates"]


def duplicate_groups(options: Options) -> list[list[int]]:
    """Groups of duplicate options (each group in library order; singletons included)."""
    initiation = np.asarray(options.initiation)
    policy = np.asarray(options.policy)
    groups: list[list[int]] = []
    for k in range(initiation.shape[0]):
        for group in groups:
            first = group[0]
            if np.array_equal(initiation[first], initiation[k]) and np.array_equal(
                policy[first][initiation[k]], policy[k][initiation[k]]
            ):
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


def merge_duplicates(library: OptionLibrary) -> tuple[OptionLibrary, list[dict]]:
    """The library with duplicates merged, and a record of each merge ({kept, merged})."""
    groups = duplicate_groups(library.options)
    if all(len(g) == 1 for g in groups):
        return library, []
    initiation, policy, termination = (np.asarray(a) for a in library.options)
    records = []
    for group in groups:
        if len(group) > 1:
            records.append({"kept": library.names[group[0]],
                            "merged": [library.names[k] for k in group[1:]]})
    first = [g[0] for g in groups]
    merged = OptionLibrary(
        Options(initiation[first], policy[first],
                np.stack([termination[g].max(axis=0) for g in groups])),
        tuple(_merged_provenance([library.provenance[k] for k in g]) for g in groups),
        library.num_actions, library.domain, library.settings,
    )
    return merged, records
