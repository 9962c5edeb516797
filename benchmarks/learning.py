"""Learning benchmarks: D-COACH from pixels with a simulated teacher, pendulum and mountain car.

    python benchmarks/learning.py [--case pendulum mountaincar] [--seeds 5] [--workers 2] [--no-record]

Each case runs the `studio simulate` command printed in its row (so anyone can rerun exactly
that), writes its outputs under benchmarks/results/<case>/ and appends a row to benchmarks/results/records.md:
command, date, machine, final normalised return, per-seed figures, feedback, world-model budget,
speed, and the curve plot's path.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from record import append_row, machine  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"

CASES = {
    "pendulum": ["--env", "pendulum", "--method", "dcoach", "--arch", "full", "--steps", "7000", "--eval-every", "500"],
    "mountaincar": ["--env", "mountaincar", "--method", "dcoach", "--arch", "full", "--steps", "2000", "--eval-every", "250"],
    "pendulum_hg_dagger": ["--env", "pendulum", "--method", "hg_dagger", "--arch", "full", "--steps", "3500", "--eval-every", "500"],
    # one process alone on the machine: does simulate keep up with real time (>= 20 steps/s)?
    "speed": ["--env", "pendulum", "--method", "dcoach", "--arch", "full", "--steps", "3500", "--eval-every", "500"],
}
FIXED_SEEDS = {"speed": (1, 1)}  # (seeds, workers)


def studio_command() -> list[str]:
    exe = Path(sys.executable).with_name("studio")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "studio.cli"]


def run_case(name: str, seeds: int, workers: int, extra: list[str]) -> tuple[str, dict, float]:
    seeds, workers = FIXED_SEEDS.get(name, (seeds, workers))
    out = RESULTS / name
    args = ["simulate", *CASES[name], "--seeds", str(seeds), "--workers", str(workers), *extra, "--out", str(out.relative_to(ROOT))]
    started = time.perf_counter()
    subprocess.run([*studio_command(), *args], cwd=ROOT, check=True)
    summary = json.loads((out / "summary.json").read_text())
    return "studio " + shlex.join(args), summary, time.perf_counter() - started


def describe(name: str, summary: dict) -> str:
    import csv

    rows = list(csv.DictReader(open(RESULTS / name / "curves.csv")))
    last = summary["curve"][-1]["step"]
    finals = [float(r["normalized"]) for r in rows if int(r["step"]) == last]
    text = (
        f"final normalized mean **{summary['final_normalized_mean']:.3f}** (per seed {', '.join(f'{x:.2f}' for x in finals)}); "
        f"final return {summary['final_return_mean']:.1f} (oracle {summary['oracle_return']:.1f}, random {summary['random_return']:.1f}); "
        f"feedback steps {summary['feedback_steps_mean']:.0f}; wm updates/step {summary['wm_updates_per_step']:.3f}; "
        f"{summary['steps_per_second']:.1f} steps/s per process; wall {summary['wall_seconds'] / 60:.1f} min"
    )
    if name == "mountaincar":  # reaching the goal pays +100, so a return above 50 means it got there

        def all_reached(step: int) -> list[bool]:
            return [all(float(x) > 50 for x in r["eval_returns"].split()) for r in rows if int(r["step"]) == step]

        reached = all_reached(last)
        first = next((p["step"] for p in summary["curve"] if all(all_reached(p["step"]))), None)
        text += (
            f"; every evaluation episode reached the goal at step {last}: {all(reached)} "
            f"({sum(reached)}/{len(reached)} seeds); first step where all did: {first}"
        )
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--case",
        nargs="+",
        default=["pendulum", "mountaincar"],
        choices=list(CASES),
        help="pendulum, mountaincar and pendulum_hg_dagger: the learning targets; speed: one seed alone, for steps/s",
    )
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-record", action="store_true")
    parser.add_argument("extra", nargs=argparse.REMAINDER, help="more `studio simulate` flags after --")
    args = parser.parse_args()
    extra = [a for a in args.extra if a != "--"]
    for name in args.case:
        command, summary, _ = run_case(name, args.seeds, args.workers, extra)
        text = describe(name, summary)
        print(f"{name}: {text}")
        if not args.no_record:
            append_row(
                "Learning (`benchmarks/learning.py`)",
                ["date", "command", "machine", "figures", "plot"],
                [f"{datetime.now(UTC):%Y-%m-%d}", f"`{command}`", machine(), text, f"[curves.png](benchmarks/results/{name}/curves.png)"],
            )


if __name__ == "__main__":
    main()
