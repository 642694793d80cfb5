"""Figures of a curriculum run (§4.5 and Appendix C.2), written atomically into its folder.

- ``task-NN_curves.png`` per task: steps per episode (log scale), return per episode and
  cumulative steps of the arms (Figs 4.11, 4.13, C.2 a-c), mean and a +-1 std band;
- ``transfer_ratio.png``: transfer ratio per task and arm with the optimal policy (Fig 4.14);
- ``time_to_threshold.png``: samples to threshold per task and arm (Fig 4.15);
- ``task-NN_npbrs_traces.png``: ArviZ traces of the log joint and K+ of each NPBRS run;
- ``library.png``: the final option library drawn on the map.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from npbrs.curriculum.metrics import threshold_steps, time_to_threshold, transfer_ratio
from npbrs.io import atomic_savefig

if TYPE_CHECKING:
    from npbrs.bphmm.result import SegmentationResult
    from npbrs.curriculum.config import CurriculumConfig
    from npbrs.curriculum.scoring import CurriculumTask
    from npbrs.envs.tabular import Domain

__all__ = ["ARM_COLORS", "ARM_LABELS", "write_figures"]

ARM_COLORS = {
    "q_learning": "tab:red",
    "options_before": "tab:blue",
    "options_after": "tab:green",
    "optimal": "goldenrod",
}
ARM_LABELS = {
    "q_learning": "Q-learning",
    "options_before": "options before the task",
    "options_after": "options after the task",
    "optimal": "optimal policy",
}


def _band(ax, values, arm, log=False):
    values = np.asarray(values, float)
    mean, std = values.mean(0), values.std(0)
    x = np.arange(1, values.shape[1] + 1)
    ax.plot(x, mean, color=ARM_COLORS[arm], label=ARM_LABELS[arm], lw=1.2)
    lower = np.maximum(mean - std, mean.min() * 0.5) if log else mean - std
    ax.fill_between(x, lower, mean + std, color=ARM_COLORS[arm], alpha=0.2, lw=0)


def _task_curves(plt, path: Path, title: str, curves: dict) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.2))
    for arm, c in curves.items():
        _band(axes[0], c["steps"], arm, log=True)
        _band(axes[1], c["returns"], arm)
        _band(axes[2], np.cumsum(np.asarray(c["steps"], float), axis=1), arm, log=True)
    for ax, ylabel in zip(
        axes, ("steps per episode", "return per episode", "cumulative steps (samples)"), strict=True
    ):
        ax.set_xlabel("episode")
        ax.set_ylabel(ylabel)
    axes[0].set_yscale("log")
    axes[2].set_yscale("log")
    axes[0].legend(fontsize="small")
    fig.suptitle(title)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=100)
    plt.close(fig)


def _bars(
    plt,
    path: Path,
    names: list[str],
    values: dict,
    ylabel: str,
    title: str,
    log=False,
    reference: float | None = None,
) -> None:
    arms = [arm for arm in ARM_COLORS if arm in values]
    width = 0.8 / max(len(arms), 1)
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * len(names) + 2), 4.2))
    for k, arm in enumerate(arms):
        means = [np.nan if v is None else v[0] for v in values[arm]]
        errors = np.array(
            [[0, 0] if v is None else [v[0] - v[1][0], v[1][1] - v[0]] for v in values[arm]], float
        ).T
        ax.bar(
            x + (k - (len(arms) - 1) / 2) * width,
            means,
            width,
            yerr=errors,
            color=ARM_COLORS[arm],
            label=ARM_LABELS[arm],
            capsize=2,
        )
    if reference is not None:
        ax.axhline(reference, color="k", lw=0.8, ls="--")
    ax.set_xticks(x, names, rotation=20)
    ax.set_ylabel(ylabel)
    if log:
        ax.set_yscale("log")
    ax.set_title(title)
    ax.legend(fontsize="small")
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=100)
    plt.close(fig)


def _rhat_text(value) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def write_figures(
    out: Path,
    config: CurriculumConfig,
    domain: Domain,
    tasks: Sequence[CurriculumTask],
    all_curves: dict,
    libraries: list,
    segmentations: Sequence[SegmentationResult],
) -> list[str]:
    """Write every figure of the run; return their file names. ``libraries``: the option
    library after each task, in order."""
    from npbrs.diagnostics import plot_traces
    from npbrs.plotting import plt
    from npbrs.skills.figures import plot_library, plot_option_refinement

    out = Path(out)
    written = []
    ratios = {arm: [] for arm in ARM_COLORS}
    ttts = {arm: [] for arm in ARM_COLORS}
    for index, task in enumerate(tasks):
        curves = all_curves[index]
        name = f"task-{index + 1:02d}"
        _task_curves(
            plt,
            out / f"{name}_curves.png",
            f"{task.name}: {task.description} (optimal {task.optimal_steps:g} steps)",
            curves,
        )
        written.append(f"{name}_curves.png")
        threshold = threshold_steps(task.optimal_steps, config.metrics.threshold_factor)
        baseline = curves["q_learning"]["returns"]
        for arm in ARM_COLORS:
            if arm not in curves:
                ratios[arm].append(None)
                ttts[arm].append(None)
                continue
            ratio = transfer_ratio(
                curves[arm]["returns"], baseline, floor=task.floor, seed=0, num_resamples=1000
            )
            ttt = time_to_threshold(
                curves[arm]["steps"],
                threshold_steps=threshold,
                seed=0,
                window=config.metrics.window,
                num_resamples=1000,
            )
            ratios[arm].append((ratio["mean"], ratio["ci95"]))
            ttts[arm].append((ttt["mean"], ttt["ci95"]))
        segmentation = segmentations[index]
        run = segmentation.run
        plot_traces(
            segmentation.to_inference_data(),
            out / f"{name}_npbrs_traces.png",
            title=f"{task.name}: NPBRS, {segmentation.num_chains} chains x "
            f"{run['num_samples']} kept sweeps; R-hat log joint "
            f"{_rhat_text(run.get('rhat_log_joint'))}, K+ "
            f"{_rhat_text(run.get('rhat_num_skills'))}",
        )
        written.append(f"{name}_npbrs_traces.png")
    names = [t.name for t in tasks]
    _bars(
        plt,
        out / "transfer_ratio.png",
        names,
        ratios,
        "transfer ratio (AUC / AUC Q-learning)",
        "transfer ratio per task (> 1: transfer helped)",
        reference=1.0,
    )
    _bars(
        plt,
        out / "time_to_threshold.png",
        names,
        ttts,
        "samples to threshold (primitive steps)",
        f"time to threshold ({config.metrics.threshold_factor:g} x optimal steps)",
        log=True,
    )
    written += ["transfer_ratio.png", "time_to_threshold.png"]
    plot_library(
        libraries[-1],
        domain,
        out / "library.png",
        config.learner.max_option_steps,
        title=f"option library after {tasks[-1].name}",
    )
    written.append("library.png")
    if plot_option_refinement(
        [(t.name, lib) for t, lib in zip(tasks, libraries, strict=True)],
        domain,
        out / "option_refinement.png",
        config.learner.max_option_steps,
    ):
        written.append("option_refinement.png")
    return written
