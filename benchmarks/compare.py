"""Method comparison: D-COACH, HG-DAgger and DAgger with a simulated teacher, one env at a time.

    python benchmarks/compare.py --env pendulum|mountaincar|carracing [--methods dcoach hg_dagger dagger]
        [--archs full] [--seeds 5] [--workers 2] [--steps N] [--eval-every N] [--report-only] [--no-record]
        [-- more studio simulate flags]

For each method x arch it runs the `studio simulate` command printed in its row into
benchmarks/results/compare_<env>/<method>_<arch>/ (with --report-only it runs nothing and uses the
outputs already there, skipping the missing ones), then `studio report` on them into
benchmarks/results/compare_<env>/ (curves.png, table.md, table.csv, report.json; normalised to
dagger_full where it exists, as the paper's Table I), and appends one row per run to BENCHMARKS.md
beside the paper's anchor (PAPER.md section 6: Fig. 4, Supplement Fig. 3, Table I).

Budgets: pendulum 7000 steps, evaluated every 500 (Fig. 4); mountain car 2000 every 250 (the
paper's runs take about 1750); car racing has no default, give --steps (evaluated every steps/10).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from learning import RESULTS, studio_command  # noqa: E402
from record import append_row  # noqa: E402

SECTION = "Method comparison (paper Fig. 4 / Supplement Fig. 3 / Table I)"
HEADER = ["date", "command", "machine", "run", "figures", "paper", "report"]
BUDGETS = {"pendulum": (7000, 500), "mountaincar": (2000, 250), "carracing": (None, None)}  # (steps, eval every)
METHODS = ("dcoach", "hg_dagger", "dagger")
ARCHS = ("full", "mless", "dpl")
REFERENCE = "dagger_full"  # Table I's 1.00

# Table I: occluded Car Racing, final return normalised to DAgger-Full.
TABLE_I = {
    "dcoach": {"full": 0.97, "mless": 0.76, "dpl": 0.68},
    "dagger": {"full": 1.00, "mless": 0.87, "dpl": 0.96},
    "hg_dagger": {"full": 0.89, "mless": 0.69, "dpl": 0.90},
}
# Fig. 4 (pendulum, 7000 steps) and Supplement Fig. 3 (mountain car, about 1750 steps), Full only.
FINDINGS = {
    "pendulum": {
        "dcoach": "Fig. 4: slower than DAgger and HG-DAgger while swinging up, overtakes them during balancing and ends highest, near the oracle",
        "hg_dagger": "Fig. 4: rises faster than D-COACH while swinging up; D-COACH ends above it",
        "dagger": "Fig. 4: rises faster than D-COACH while swinging up; D-COACH ends above it",
    },
    "mountaincar": {
        "dagger": "Supp. Fig. 3: the fastest of the three; reaches the oracle's return",
        "hg_dagger": "Supp. Fig. 3: second, after DAgger; reaches the oracle's return",
        "dcoach": "Supp. Fig. 3: the slowest of the three; reaches the oracle's return",
    },
}


def paper_anchor(env: str, method: str, arch: str) -> str:
    if env == "carracing":
        return f"Table I: {TABLE_I[method][arch]:.2f} (vs DAgger-Full)"
    if arch == "full" and method in FINDINGS.get(env, {}):
        return FINDINGS[env][method]
    return "no anchor in the paper"


def _relative(path: Path) -> str:
    return os.path.relpath(path, ROOT)


def simulate_args(env: str, method: str, arch: str, steps: int, eval_every: int, seeds: int, workers: int,
                  first_seed: int, extra: list[str], out: Path) -> list[str]:
    args = ["simulate", "--env", env, "--method", method, "--arch", arch, "--steps", str(steps), "--eval-every",
            str(eval_every), "--seeds", str(seeds), "--workers", str(workers)]
    if first_seed:
        args += ["--first-seed", str(first_seed)]
    return args + [*extra, "--out", _relative(out)]


def command_of(summary: dict, out: Path, extra: list[str]) -> str:
    """The `studio simulate` command that made ``summary`` (its flags beyond these are in its config)."""
    return "studio " + shlex.join(simulate_args(
        summary["env"], summary["method"], summary["arch"], summary["steps"], summary["eval_every"],
        len(summary["seeds"]), summary["workers"], summary["seeds"][0], extra, out))


def figures(row: dict, rows: list[dict], reference: bool) -> str:
    rank = 1 + sum(other["final_normalized_mean"] > row["final_normalized_mean"] for other in rows)
    text = (f"final normalised **{row['final_normalized_mean']:.3f}** [min {row['final_normalized_min']:.2f}, "
            f"max {row['final_normalized_max']:.2f}] over {row['seeds']} seeds (rank {rank} of {len(rows)}); "
            f"mean after step 0 {row['curve_normalized_mean']:.3f}; "
            f"final return {row['final_return_mean']:.1f} (oracle {row['oracle_return']:.1f}, random "
            f"{row['random_return']:.1f})")
    if reference:
        text += f"; vs DAgger-Full **{row['vs_reference']:.2f}**"
    if row["steps_to_reach"] is None:
        text += "; normalised mean never >= 0.9"
    else:
        text += f"; normalised mean >= 0.9 first at step {row['steps_to_reach']}"
    return text + f"; feedback steps {row['feedback_steps_mean']:.0f}; wall {row['wall_minutes']:.1f} min"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", required=True, choices=list(BUDGETS))
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--archs", nargs="+", default=["full"], choices=ARCHS)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--steps", type=int, default=None, help="training steps per seed (default: the env's budget)")
    parser.add_argument("--eval-every", type=int, default=None, help="steps between evaluations (default: the env's)")
    parser.add_argument("--report-only", action="store_true", help="run nothing; report the outputs already there")
    parser.add_argument("--no-record", action="store_true", help="do not append to BENCHMARKS.md")
    parser.add_argument("extra", nargs=argparse.REMAINDER, help="more `studio simulate` flags after --")
    args = parser.parse_args()
    extra = [a for a in args.extra if a != "--"]
    steps, eval_every = BUDGETS[args.env]
    steps = args.steps or steps
    if steps is None and not args.report_only:
        parser.error(f"--env {args.env} has no default budget: give --steps")
    eval_every = args.eval_every or eval_every or max(1, (steps or 10) // 10)

    folder = RESULTS / f"compare_{args.env}"
    commands = {}
    for method in args.methods:
        for arch in args.archs:
            out = folder / f"{method}_{arch}"
            if not args.report_only:
                sim = simulate_args(args.env, method, arch, steps, eval_every, args.seeds, args.workers,
                                    args.first_seed, extra, out)
                print("studio " + shlex.join(sim), flush=True)
                subprocess.run([*studio_command(), *sim], cwd=ROOT, check=True)
            if not (out / "summary.json").exists():
                print(f"skipping {_relative(out)}: no summary.json (not run yet, or still running)")
                continue
            commands[out] = command_of(json.loads((out / "summary.json").read_text()), out, extra)
    if not commands:
        sys.exit(f"no finished runs under {_relative(folder)}: nothing to report")

    reference = folder / REFERENCE
    report = ["report", *(_relative(out) for out in commands), "--out", _relative(folder),
              "--title", f"{args.env}: {', '.join(out.name for out in commands)}, simulated teacher"]
    if (reference / "summary.json").exists():
        report += ["--normalize-to", _relative(reference)]
    print("studio " + shlex.join(report), flush=True)
    subprocess.run([*studio_command(), *report], cwd=ROOT, check=True)

    result = json.loads((folder / "report.json").read_text())
    rows, has_reference = result["rows"], result["reference"] is not None
    benchmark = "python benchmarks/compare.py " + shlex.join(sys.argv[1:])
    for out, row in zip(commands, rows):
        text = figures(row, rows, has_reference)
        print(f"{row['run']}: {text}")
        if not args.no_record:
            link = _relative(folder)
            append_row(SECTION, HEADER, [
                f"{datetime.now(timezone.utc):%Y-%m-%d}", f"`{benchmark}`; the run: `{commands[out]}`",
                f"{platform.machine()}, {os.cpu_count()} cores", row["run"], text,
                paper_anchor(args.env, row["method"], row["arch"]),
                f"[table.md]({link}/table.md), [curves.png]({link}/curves.png)",
            ])


if __name__ == "__main__":
    main()
