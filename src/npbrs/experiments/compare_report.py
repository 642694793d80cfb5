"""The report of a comparison of NPBRS inference settings (`npbrs.experiments.compare`).

`ComparisonResult` holds the table -- one row per (setting, seed) run, its columns
`COLUMNS`, of which `TIMING_COLUMNS` are the only ones to differ between executors -- and
the rankings by predictive fit per seed, and gives the report: per-setting summaries (mean,
minimum and maximum over seeds), ``comparison.csv``, ``.json``, ``.md`` and ``.png``
(`ComparisonResult.write`). `format_value` is how the tables show a column's value.
"""

from __future__ import annotations

import csv
import io
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from npbrs.experiments.inference_settings import Setting

__all__ = ["COLUMNS", "TIMING_COLUMNS", "ComparisonResult", "format_value"]

#: Columns of a run's row, in table order: (key, heading).
COLUMNS = (
    ("setting", "setting"),
    ("seed", "seed"),
    ("wall_seconds", "wall s"),
    ("sweeps_per_second", "chain-sweeps/s"),
    ("rhat_log_joint", "R-hat log joint"),
    ("ess_log_joint", "ESS log joint"),
    ("rhat_num_skills", "R-hat K+"),
    ("ess_num_skills", "ESS K+"),
    ("ess_per_second_log_joint", "ESS/s log joint"),
    ("ess_per_second_num_skills", "ESS/s K+"),
    ("num_skills", "K+"),
    ("max_skills", "K_max"),
    ("log_joint", "log joint"),
    ("hamming", "Hamming"),
    ("elpd_loo", "elpd_loo"),
    ("elpd_loo_se", "elpd_loo se"),
    ("p_loo", "p_loo"),
    ("pareto_k_bad", "Pareto k > 0.7"),
)
#: Columns that measure time: the only ones allowed to differ between executors.
TIMING_COLUMNS = (
    "wall_seconds",
    "sweeps_per_second",
    "ess_per_second_log_joint",
    "ess_per_second_num_skills",
)
METRICS = tuple(key for key, _ in COLUMNS[2:])


def _summary(rows: list[dict]) -> dict:
    """Per metric: mean, min, max over the rows (None where no row has a value)."""
    out = {}
    for key in METRICS:
        values = [r[key] for r in rows if r[key] is not None]
        out[key] = (
            None
            if not values
            else {
                "mean": float(np.mean(values)),
                "min": float(min(values)),
                "max": float(max(values)),
            }
        )
    return out


def format_value(value: float | str | None, key: str) -> str:
    """A value of column ``key`` as the tables show it (``n/a``: undefined)."""
    if value is None:
        return "n/a"
    if key == "setting":
        return str(value)
    if key in ("seed", "num_skills", "max_skills", "pareto_k_bad") and float(value).is_integer():
        return str(int(value))
    if key in ("num_skills", "max_skills", "pareto_k_bad"):  # a mean over seeds
        return f"{value:.2f}"
    if key in (
        "ess_log_joint",
        "ess_num_skills",
        "wall_seconds",
        "sweeps_per_second",
        "ess_per_second_log_joint",
        "ess_per_second_num_skills",
    ):
        return f"{value:.1f}"
    if key in ("log_joint", "elpd_loo", "elpd_loo_se", "p_loo"):
        return f"{value:.2f}"
    return f"{value:.3f}"


def _format_summary(cell, key: str) -> str:
    """``mean (min–max)``, or the value alone when every seed gave the same."""
    if cell is None:
        return "n/a"
    mean = format_value(cell["mean"], key)
    if cell["min"] == cell["max"]:
        return mean
    return f"{mean} ({format_value(cell['min'], key)}–{format_value(cell['max'], key)})"


@dataclass
class ComparisonResult:
    """The rows of a comparison (one per setting and seed), per-setting summaries, and the
    metadata of the run (`npbrs.io.run_metadata`)."""

    settings: list[Setting]
    seeds: list[int]
    rows: list[dict]
    metadata: dict
    demos_description: str = ""
    has_truth: bool = True
    rankings: dict[int, list[dict]] = field(default_factory=dict)

    @property
    def summary(self) -> dict[str, dict]:
        """setting name -> metric -> {mean, min, max} (None where undefined)."""
        return {
            s.name: _summary([r for r in self.rows if r["setting"] == s.name])
            for s in self.settings
        }

    def to_csv(self) -> str:
        """One line per run; ``n/a`` for an undefined value."""
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow([key for key, _ in COLUMNS])
        for row in self.rows:
            writer.writerow(["n/a" if row[key] is None else row[key] for key, _ in COLUMNS])
        return buffer.getvalue()

    def to_json(self) -> dict:
        return {
            **self.metadata,
            "demonstrations": self.demos_description,
            "seeds": self.seeds,
            "settings": [s.to_json() for s in self.settings],
            "columns": {key: heading for key, heading in COLUMNS},
            "timing_columns": list(TIMING_COLUMNS),
            "rows": self.rows,
            "summary": self.summary,
            "rankings": {str(seed): ranking for seed, ranking in self.rankings.items()},
        }

    def to_markdown(self) -> str:
        n = len(self.seeds)
        lines = [
            f"# NPBRS settings compared on {self.demos_description}",
            "",
            f"{len(self.settings)} settings x {n} seeds ({', '.join(map(str, self.seeds))}"
            "), the same seeds for every setting.",
            "",
        ]
        lines += ["| setting | changes | chains x (warmup + samples) |", "| --- | --- | --- |"]
        lines += [
            f"| {s.name} | {s.describe()} | {s.chains} x ({s.warmup} + {s.samples}) |"
            for s in self.settings
        ]
        headings = [heading for key, heading in COLUMNS if key != "seed"]
        lines += [
            "",
            f"## Per setting: mean (min–max) over {n} seeds",
            "",
            "| " + " | ".join(headings) + " |",
            "|" + " --- |" * len(headings),
        ]
        summary = self.summary
        for s in self.settings:
            cells = [s.name] + [_format_summary(summary[s.name][key], key) for key in METRICS]
            lines.append("| " + " | ".join(cells) + " |")
        lines += [
            "",
            "## Per run",
            "",
            "| " + " | ".join(h for _, h in COLUMNS) + " |",
            "|" + " --- |" * len(COLUMNS),
        ]
        for row in self.rows:
            lines.append(
                "| " + " | ".join(format_value(row[key], key) for key, _ in COLUMNS) + " |"
            )
        lines += [
            "",
            "chain-sweeps/s: every chain's sweeps (warmup included) per second of "
            "NPBRS wall time, compilation included; wall s: the whole job. R-hat and "
            "ESS (bulk) are ArviZ's, over the kept draws of all chains; n/a: undefined "
            "(e.g. a value that never changed). ESS/s: that ESS per second of NPBRS "
            "wall time less its compilation (warmup included).",
        ]
        if not self.has_truth:
            lines.append("Hamming: n/a, the demonstrations carry no true segmentation (true_z).")
        else:
            lines.append(
                "Hamming: of the chosen state to the true segmentation, after the best relabelling."
            )
        lines.append(
            "elpd_loo: PSIS-LOO over trajectories of log p(a_i | s_i, f_i, eta_i, w), "
            "the modes summed out (higher is better); p_loo: the effective number "
            "of parameters; Pareto k > 0.7: trajectories whose estimate is "
            "unreliable."
        )
        lines += self._ranking_markdown()
        return "\n".join(lines) + "\n"

    def _ranking_markdown(self) -> list[str]:
        if not self.rankings:
            return []
        lines = [
            "",
            "## Predictive fit: settings ranked by arviz.compare, per seed",
            "",
            "| seed | rank | setting | elpd_loo | se | elpd_diff | dse | p_loo | weight "
            "| Pareto k warning |",
            "|" + " --- |" * 10,
        ]
        for seed, ranking in self.rankings.items():
            for entry in ranking:
                cells = [str(seed), str(entry["rank"]), entry["setting"]] + [
                    "n/a" if entry[key] is None else f"{entry[key]:.2f}"
                    for key in ("elpd_loo", "se", "elpd_diff", "dse", "p_loo", "weight")
                ]
                lines.append(
                    "| " + " | ".join(cells + ["yes" if entry["warning"] else "no"]) + " |"
                )
        lines += [
            "",
            "elpd_diff is to the best setting of the seed and dse its standard error: "
            "a difference of a few dse or less does not separate two settings.",
        ]
        return lines

    def plot(self, path: str | os.PathLike) -> Path:
        """One panel per metric; a point per seed and a bar at the mean, per setting."""
        from npbrs.diagnostics import ESS_MIN, RHAT_MAX
        from npbrs.io import atomic_savefig
        from npbrs.plotting import plt

        panels = [
            key
            for key in METRICS
            if key not in ("max_skills", "log_joint", "elpd_loo_se", "pareto_k_bad")
        ]
        headings = dict(COLUMNS)
        fig, axes = plt.subplots(
            2, (len(panels) + 1) // 2, figsize=(3.2 * ((len(panels) + 1) // 2), 6.4), squeeze=False
        )
        names = [s.name for s in self.settings]
        n = len(self.seeds)
        offsets = np.linspace(-0.15, 0.15, n) if n > 1 else np.zeros(1)  # no random jitter
        for ax, key in zip(axes.flat, panels, strict=False):
            ax.set_title(headings[key], fontsize=10)
            for x, name in enumerate(names):
                values = [r[key] for r in self.rows if r["setting"] == name]
                errors = [
                    r["elpd_loo_se"] if key == "elpd_loo" else None
                    for r in self.rows
                    if r["setting"] == name
                ]
                for offset, value, error in zip(offsets, values, errors, strict=True):
                    if value is not None:
                        ax.errorbar(
                            x + offset,
                            value,
                            yerr=error,
                            fmt="o",
                            color=f"C{x % 10}",
                            ms=5,
                            capsize=2,
                        )
                known = [v for v in values if v is not None]
                if known:
                    ax.hlines(np.mean(known), x - 0.3, x + 0.3, color="k", lw=1.5)
            if key.startswith("rhat"):
                ax.axhline(RHAT_MAX, color="grey", ls="--", lw=1)
            elif key in ("ess_log_joint", "ess_num_skills"):  # not the per-second ones
                ax.axhline(ESS_MIN, color="grey", ls="--", lw=1)
            if not any(r[key] is not None for r in self.rows):
                ax.text(0.5, 0.5, "n/a", ha="center", va="center", transform=ax.transAxes)
            ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
            ax.set_xlim(-0.6, len(names) - 0.4)
        for ax in list(axes.flat)[len(panels) :]:
            ax.axis("off")
        fig.suptitle(f"NPBRS settings, {n} seeds each (points: seeds; bars: means)", fontsize=11)
        fig.tight_layout()
        atomic_savefig(fig, path, dpi=110)
        plt.close(fig)
        return Path(path)

    def write(self, out_dir: str | os.PathLike) -> list[Path]:
        """``comparison.md``, ``.csv``, ``.json`` and ``.png`` in ``out_dir``, written as a
        unit (`npbrs.folders.output_folder`)."""
        from npbrs.folders import output_folder
        from npbrs.io import atomic_write_json, atomic_write_text

        names = ["comparison.md", "comparison.csv", "comparison.json", "comparison.png"]
        with output_folder(out_dir, command="compare") as out:
            atomic_write_text(out / names[0], self.to_markdown())
            atomic_write_text(out / names[1], self.to_csv())
            atomic_write_json(out / names[2], self.to_json())
            self.plot(out / names[3])
        return [Path(out_dir) / name for name in names]
