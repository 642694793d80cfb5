"""Regenerate the shipped results in ``models/`` and compare them with the shipped files.

Every folder of ``models/`` was written by a command of this package (``models/README.md``
names it). This script runs the same commands, with the same seeds, into a scratch folder
and compares what they write with what is shipped: every number and string must be equal
(floats exactly), except what cannot repeat -- wall times and rates (keys naming
``seconds`` or ``per_second``), package versions, output paths -- and the recorded config,
whose layout may change while its values do not (a changed value shows in the numbers).

    python scripts/check_models.py                      # every run (about 1.5 h on 2 cores)
    python scripts/check_models.py --runs paper-protocol curriculum-quick
    python scripts/check_models.py --runs taxi-segment --keep /tmp/regenerated
    python scripts/check_models.py --runs paper-protocol --against b184952

Floating-point results are bit-identical on one machine but not across CPUs: XLA compiles
for the CPU it runs on, and a last-digit difference can flip an accept/reject decision of
a long chain. So a refactor is checked with ``--against REV``: the same commands also run
on the code of commit REV (a temporary ``git worktree``), in the same invocation on the
same machine, and the current code's files are compared with REV's; the shipped files are
still compared, for information.

It exits 0 when every compared file is equal (with ``--against``: the current code's with
REV's), 1 when any differs (the differences are printed, at most ``--most`` per file), and
2 on bad arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"

#: Keys whose values cannot repeat between two runs, or whose layout may change.
VOLATILE = re.compile(r"seconds|per_second|_version$|^python$|^config$|^out$")

#: Result keys renamed since the shipped files were written: shipped name -> current name.
RENAMED: dict[str, str] = {}


@dataclass(frozen=True)
class Run:
    """Commands (``{out}`` is the scratch folder) and the (shipped, regenerated) pairs."""

    commands: tuple[tuple[str, ...], ...]
    files: tuple[tuple[str, str], ...]


#: The console script installed beside this interpreter (``PYTHONPATH`` picks the code).
NPBRS = (str(Path(sys.executable).with_name("npbrs")),)
PAPER_SYNTH = NPBRS + (
    "synth",
    "--env",
    "four-rooms",
    "--skills",
    "3",
    "--trajectories",
    "16",
    "--length",
    "128",
    "--switch-prob",
    "0.02",
    "--out",
    "{out}/demos.npz",
)
TAXI_DEMOS = NPBRS + (
    "demonstrate",
    "--env",
    "gymnasium:Taxi-v4",
    "--policy",
    "optimal",
    "--episodes",
    "300",
    "--out",
    "{out}/taxi.json",
)
TAXI_SEGMENT = NPBRS + ("segment", "{out}/taxi.json", "--env", "gymnasium:Taxi-v4", "--chains", "4")

RUNS: dict[str, Run] = {
    "curriculum-quick": Run(
        commands=(NPBRS + ("curriculum", "--preset", "quick", "--out", "{out}/run"),),
        files=(
            ("curriculum-quick/results.json", "run/results.json"),
            ("curriculum-quick/library/library.json", "run/library/library.json"),
            ("curriculum-quick/library/library.npz", "run/library/library.npz"),
        ),
    ),
    "paper-protocol": Run(
        commands=(
            PAPER_SYNTH,
            NPBRS
            + (
                "compare",
                "{out}/demos.npz",
                "--env",
                "four-rooms",
                "--seeds",
                "2",
                "--setting",
                "kmax3:max_skills=3,max_skills_limit=3",
                "--setting",
                "default",
                "--setting",
                "tiles2:reward_features=tiles2",
                "--setting",
                "tiles3:reward_features=tiles3",
                "--out",
                "{out}/compare",
            ),
            NPBRS
            + (
                "segment",
                "{out}/demos.npz",
                "--env",
                "four-rooms",
                "--until-rhat",
                "none",
                "--out",
                "{out}/seg",
            ),
        ),
        files=(
            ("paper-protocol/comparison.json", "compare/comparison.json"),
            ("paper-protocol/segment_summary.json", "seg/summary.json"),
        ),
    ),
    "taxi-segment": Run(
        commands=(
            TAXI_DEMOS,
            TAXI_SEGMENT + ("--out", "{out}/seg"),
            TAXI_SEGMENT + ("--until-rhat", "none", "--out", "{out}/seg-fixed"),
        ),
        files=(
            ("taxi/segment_states_summary.json", "seg/summary.json"),
            ("taxi/segment_states_fixed_summary.json", "seg-fixed/summary.json"),
        ),
    ),
    "taxi": Run(
        commands=(
            NPBRS + ("taxi", "--out", "{out}/taxi"),
            NPBRS
            + (
                "taxi",
                "--features",
                "variables",
                "--max-sweeps",
                "8000",
                "--out",
                "{out}/variables",
            ),
        ),
        files=(
            ("taxi/results.json", "taxi/results.json"),
            ("taxi/library/library.json", "taxi/library/library.json"),
            ("taxi/library/library.npz", "taxi/library/library.npz"),
            ("taxi/variables/results.json", "variables/results.json"),
        ),
    ),
    "split-merge": Run(
        commands=(
            (sys.executable, "{root}/benchmarks/compare_split_merge.py", "--out", "{out}/sm"),
            (
                sys.executable,
                "{root}/benchmarks/compare_split_merge.py",
                "--out",
                "{out}/sm3",
                "--problems",
                "curriculum",
                "--seed",
                "3",
                "--seeds",
                "2",
            ),
        ),
        files=(
            ("split-merge/paper/comparison.json", "sm/paper/comparison.json"),
            ("split-merge/curriculum/comparison.json", "sm/curriculum/comparison.json"),
            (
                "split-merge/curriculum-from-seed-3/comparison.json",
                "sm3/curriculum/comparison.json",
            ),
        ),
    ),
}


def _equal_scalars(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def json_differences(shipped, regenerated, path: str = "") -> list[str]:
    """Where two JSON values differ, as ``path: shipped != regenerated`` lines."""
    if isinstance(shipped, dict) and isinstance(regenerated, dict):
        shipped = {RENAMED.get(k, k): v for k, v in shipped.items()}
        out = []
        for key in sorted(set(shipped) | set(regenerated)):
            if VOLATILE.search(key):
                continue
            where = f"{path}.{key}"
            if key not in regenerated:
                out.append(f"{where}: missing in the regenerated file")
            elif key not in shipped:
                out.append(f"{where}: not in the shipped file")
            else:
                out += json_differences(shipped[key], regenerated[key], where)
        return out
    if isinstance(shipped, list) and isinstance(regenerated, list):
        if len(shipped) != len(regenerated):
            return [f"{path}: {len(shipped)} items != {len(regenerated)}"]
        out = []
        for i, (a, b) in enumerate(zip(shipped, regenerated, strict=True)):
            out += json_differences(a, b, f"{path}[{i}]")
        return out
    if _equal_scalars(shipped, regenerated):
        return []
    return [f"{path}: {shipped!r} != {regenerated!r}"]


def npz_differences(shipped: Path, regenerated: Path) -> list[str]:
    """Arrays of two ``.npz`` files that differ (names, shapes, dtypes or any value)."""
    with np.load(shipped, allow_pickle=False) as a, np.load(regenerated, allow_pickle=False) as b:
        out = [f"{name}: only in one file" for name in sorted(set(a.files) ^ set(b.files))]
        for name in sorted(set(a.files) & set(b.files)):
            x, y = a[name], b[name]
            if x.shape != y.shape or x.dtype != y.dtype:
                out.append(f"{name}: {x.dtype}{list(x.shape)} != {y.dtype}{list(y.shape)}")
            elif not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                out.append(f"{name}: {int(np.sum(x != y))} values differ")
        return out


def file_differences(shipped: Path, regenerated: Path) -> list[str]:
    if not regenerated.exists():
        return ["not written by the run"]
    if shipped.suffix == ".npz":
        return npz_differences(shipped, regenerated)
    return json_differences(json.loads(shipped.read_text()), json.loads(regenerated.read_text()))


def regenerate(name: str, run: Run, out: Path, code: Path) -> bool:
    """Run ``run``'s commands on the code of the checkout ``code`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": str(code / "src")}
    for command in run.commands:
        command = [part.format(out=out, root=code) for part in command]
        print(f"[{name}] {Path(command[0]).name} {' '.join(command[1:])}", flush=True)
        done = subprocess.run(command, cwd=code, env=env, stdout=subprocess.DEVNULL)
        if done.returncode != 0:
            print(f"[{name}] FAILED: exit {done.returncode}")
            return False
    return True


def compare_files(name: str, pairs: list[tuple[str, Path, Path]], most: int) -> bool:
    """Compare each (label, reference, regenerated) pair; print the differences."""
    equal = True
    for label, reference, regenerated in pairs:
        if not reference.is_file() or not regenerated.is_file():
            missing = reference if not reference.is_file() else regenerated
            print(f"[{name}] {label}: {missing} does not exist")
            equal = False
            continue
        differences = file_differences(reference, regenerated)
        equal &= not differences
        print(
            f"[{name}] {label}: "
            f"{'identical' if not differences else f'{len(differences)} differences'}"
        )
        for line in differences[:most]:
            print(f"    {line}")
    return equal


def check(name: str, run: Run, out: Path, most: int, against: Path | None) -> bool:
    start = time.perf_counter()
    current = out / "current" if against else out
    if not regenerate(name, run, current, ROOT):
        return False
    equal = compare_files(
        name,
        [(f"models/{shipped}", MODELS / shipped, current / new) for shipped, new in run.files],
        most,
    )
    if against is not None:
        if not regenerate(f"{name} @ {against.name}", run, out / "against", against):
            return False
        equal = compare_files(
            name,
            [
                (f"{new} against {against.name}", out / "against" / new, current / new)
                for _, new in run.files
            ],
            most,
        )
    print(f"[{name}] {time.perf_counter() - start:.0f} s", flush=True)
    return equal


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--runs",
        nargs="+",
        choices=sorted(RUNS),
        default=sorted(RUNS),
        help="which shipped results to regenerate (default: all)",
    )
    parser.add_argument(
        "--keep",
        type=Path,
        help="write the regenerated files here (default: a temporary folder, removed at the end)",
    )
    parser.add_argument(
        "--most", type=int, default=20, help="differences printed per file (default 20)"
    )
    parser.add_argument(
        "--against",
        metavar="REV",
        help="also run the commands on the code of commit REV and compare with it",
    )
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="npbrs-models-") as scratch:
        root = args.keep or Path(scratch)
        against = None
        if args.against:
            against = Path(scratch) / f"code-{args.against}"
            added = subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(against), args.against],
                stdout=subprocess.DEVNULL,
            )
            if added.returncode != 0:
                print(f"check_models: --against {args.against!r} is not a commit of this checkout")
                return 2
        try:
            results = {
                name: check(name, RUNS[name], root / name, args.most, against) for name in args.runs
            }
        finally:
            if against is not None:
                subprocess.run(
                    ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(against)]
                )
    what = f"as at {args.against}" if args.against else "as shipped"
    for name, equal in results.items():
        print(f"{name}: {'identical' if equal else 'DIFFERENT'} ({what})")
    return 0 if all(results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
