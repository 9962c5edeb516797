"""Why does M-less SRL beat Full on occluded Car Racing here? D-COACH-Full under five changes.

    python benchmarks/diagnostics/ablations.py [--only NAME ...] [--workers 1] [--report-only] [--no-record]

Each ablation is one `studio simulate` run of D-COACH on `carracing` (3 seeds unless noted,
evaluated on 2 fixed tracks), written to benchmarks/results/carracing_ablations/<name>/:

    dcoach_full_wm1         the reference's world-model budget, 1.0 iteration per step (6.7x the default)
    dcoach_full_window      the actor's LSTM state recomputed over the last 10 steps, as training sees it
    dcoach_full_noactions   zeros instead of the executed actions into the LSTM (--lstm-actions off)
    dcoach_full_12k         Full for 12000 steps (2 seeds), to see whether it overtakes later
    dcoach_mless_12k        M-less for 12000 steps (2 seeds), its partner

Then `studio report` puts them beside the Table I runs benchmarks/results/compare_carracing/
dcoach_full and dcoach_mless (6000 steps, same seeds, same evaluation tracks) into
benchmarks/results/carracing_ablations/ and one row per ablation goes into benchmarks/results/records.md.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

from learning import RESULTS, studio_command  # noqa: E402
from record import append_row, machine  # noqa: E402

SECTION = "Car racing ablations of D-COACH-Full (`benchmarks/diagnostics/ablations.py`)"
HEADER = ["date", "command", "machine", "run", "changed", "figures", "report"]
EVAL = ["--eval-episodes", "2"]
ABLATIONS = {  # name: (arch, steps, eval every, seeds, extra flags, what changed)
    "dcoach_full_wm1": ("full", 6000, 2000, 3, ["--wm-updates-per-step", "1.0"], "world model 1.0 iteration per step"),
    "dcoach_full_window": ("full", 6000, 2000, 3, ["--actor-memory", "window"], "actor's LSTM state over the last 10 steps"),
    "dcoach_full_noactions": ("full", 6000, 2000, 3, ["--lstm-actions", "off"], "no executed actions into the LSTM"),
    "dcoach_full_12k": ("full", 12000, 3000, 2, [], "12000 steps"),
    "dcoach_mless_12k": ("mless", 12000, 3000, 2, [], "M-less, 12000 steps"),
}
BASELINES = ("dcoach_full", "dcoach_mless")  # in benchmarks/results/compare_carracing/


def simulate_args(name: str, workers: int, out: Path) -> list[str]:
    arch, steps, every, seeds, extra, _ = ABLATIONS[name]
    return [
        "simulate",
        "--env",
        "carracing",
        "--method",
        "dcoach",
        "--arch",
        arch,
        "--steps",
        str(steps),
        "--eval-every",
        str(every),
        "--seeds",
        str(seeds),
        "--workers",
        str(workers),
        *EVAL,
        *extra,
        "--out",
        os.path.relpath(out, ROOT),
    ]


def command_of(summary: dict, out: Path, extra: list[str]) -> str:
    """The `studio simulate` command that made ``summary`` (its flags beyond these are in its config)."""
    args = [
        "simulate",
        "--env",
        summary["env"],
        "--method",
        summary["method"],
        "--arch",
        summary["arch"],
        "--steps",
        str(summary["steps"]),
        "--eval-every",
        str(summary["eval_every"]),
        "--seeds",
        str(len(summary["seeds"])),
        "--workers",
        str(summary["workers"]),
    ]
    if summary["seeds"][0]:
        args += ["--first-seed", str(summary["seeds"][0])]
    return "studio " + shlex.join([*args, *extra, "--out", os.path.relpath(out, ROOT)])


def figures(row: dict, rows: list[dict]) -> str:
    """One run's figures from `studio report`'s report.json row, as benchmarks/results/records.md gives them."""
    rank = 1 + sum(other["final_normalized_mean"] > row["final_normalized_mean"] for other in rows)
    text = (
        f"final normalised **{row['final_normalized_mean']:.3f}** [min {row['final_normalized_min']:.2f}, "
        f"max {row['final_normalized_max']:.2f}] over {row['seeds']} seeds (rank {rank} of {len(rows)}); "
        f"mean after step 0 {row['curve_normalized_mean']:.3f}; "
        f"final return {row['final_return_mean']:.1f} (oracle {row['oracle_return']:.1f}, random "
        f"{row['random_return']:.1f})"
    )
    if row["steps_to_reach"] is None:
        text += "; normalised mean never >= 0.9"
    else:
        text += f"; normalised mean >= 0.9 first at step {row['steps_to_reach']}"
    return text + f"; feedback steps {row['feedback_steps_mean']:.0f}; wall {row['wall_minutes']:.1f} min"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", nargs="+", choices=list(ABLATIONS), default=list(ABLATIONS), help="run only these")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--report-only", action="store_true", help="run nothing; report the outputs already there")
    parser.add_argument("--no-record", action="store_true", help="do not append to benchmarks/results/records.md")
    args = parser.parse_args()
    folder = RESULTS / "carracing_ablations"
    runs = [RESULTS / "compare_carracing" / name for name in BASELINES]
    for name in args.only:
        out = folder / name
        if not args.report_only:
            sim = simulate_args(name, args.workers, out)
            print("studio " + shlex.join(sim), flush=True)
            subprocess.run([*studio_command(), *sim], cwd=ROOT, check=True)
    runs += [folder / name for name in ABLATIONS if (folder / name / "summary.json").exists()]
    runs = [run for run in runs if (run / "summary.json").exists()]
    if len(runs) <= len(BASELINES):
        sys.exit(f"no finished ablations under {os.path.relpath(folder, ROOT)}: nothing to report")
    report = [
        "report",
        *(os.path.relpath(run, ROOT) for run in runs),
        "--out",
        os.path.relpath(folder, ROOT),
        "--title",
        "carracing, D-COACH: Full and M-less (6000 steps) beside the ablations",
    ]
    print("studio " + shlex.join(report), flush=True)
    subprocess.run([*studio_command(), *report], cwd=ROOT, check=True)
    rows = json.loads((folder / "report.json").read_text())["rows"]
    benchmark = "python benchmarks/diagnostics/ablations.py " + shlex.join(sys.argv[1:])
    link = os.path.relpath(folder, ROOT)
    for run, row in zip(runs, rows):
        text = figures(row, rows)
        print(f"{row['run']}: {text}")
        if args.no_record or row["run"] not in args.only:
            continue
        summary = json.loads((run / "summary.json").read_text())
        extra = ABLATIONS[row["run"]][4]
        append_row(
            SECTION,
            HEADER,
            [
                f"{datetime.now(UTC):%Y-%m-%d}",
                f"`{benchmark}`; the run: `{command_of(summary, run, [*EVAL, *extra])}`",
                machine(),
                row["run"],
                ABLATIONS[row["run"]][5],
                text,
                f"[table.md]({link}/table.md), [curves.png]({link}/curves.png)",
            ],
        )


if __name__ == "__main__":
    main()
