"""Method comparison: D-COACH, HG-DAgger and DAgger with a simulated teacher, one env at a time.

    python benchmarks/compare.py --env pendulum|mountaincar|carracing [--methods dcoach hg_dagger dagger]
        [--archs full] [--seeds 5] [--first-seed 0] [--workers 2] [--backend local|ray] [--address A]
        [--steps N] [--eval-every N] [--set 'eval_episodes = 2' ...] [--out DIR] [--report-only] [--record]

A thin caller of `studio sweep` and `studio report`: it writes the sweep's spec (methods x archs
x seeds; the env's budget and every --set line, TOML, in [base]) to OUT/compare.toml, runs the
`studio sweep` command it prints (resumable: rerun it to continue), then `studio report OUT`
(OUT/report: a plot, table.md with the 95 % intervals and the paper's numbers, report.json), and
prints one line of figures per configuration beside the paper's own figure for it.

It writes outside the repo (OUT defaults to $TMPDIR/studio-benchmarks/compare_<env>) unless
asked to record: --record puts OUT under benchmarks/results/compare_<env>_sweep and appends one row
per configuration to benchmarks/results/records.md.

Budgets: pendulum 7000 steps, evaluated every 500 (Fig. 4); mountain car 2000 every 250 (the
paper's runs take about 1750); car racing has no default, give --steps (evaluated every steps/10).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tempfile
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from learning import RESULTS, studio_command  # noqa: E402
from record import append_row, machine  # noqa: E402

from studio.results import paper  # noqa: E402

SECTION = "Method comparison (paper Fig. 4 / Supplement Fig. 3 / Table I)"
HEADER = ["date", "command", "machine", "run", "figures", "paper", "report"]
BUDGETS = {"pendulum": (7000, 500), "mountaincar": (2000, 250), "carracing": (None, None)}  # (steps, eval every)
METHODS = ("dcoach", "hg_dagger", "dagger")
ARCHS = ("full", "mless", "dpl")


def _shown(path: Path) -> str:
    """A path as the printed commands give it: relative inside the repo, absolute outside."""
    path = path.resolve()
    return os.path.relpath(path, ROOT) if path.is_relative_to(ROOT) else str(path)


def spec_text(
    env: str, methods: list[str], archs: list[str], steps: int, eval_every: int, seeds: int, first_seed: int, settings: list[str]
) -> str:
    """The sweep's TOML: the budget and --set lines in [base], methods x archs x seeds in [grid]."""
    lines = [
        "# written by benchmarks/compare.py",
        "[base]",
        f"env = {json.dumps(env)}",
        f"steps = {steps}",
        f"eval_every = {eval_every}",
        *settings,
        "",
        "[grid]",
        f"method = {json.dumps(methods)}",
        f"arch = {json.dumps(archs)}",
        f"seeds = {json.dumps(list(range(first_seed, first_seed + seeds)))}",
    ]
    return "\n".join(lines) + "\n"


def figures(row: dict, rows: list[dict]) -> str:
    """One configuration's figures, as the records' rows give them."""
    rank = 1 + sum(other["final_normalized_mean"] > row["final_normalized_mean"] for other in rows)
    text = (
        f"final normalised **{row['final_normalized_mean']:.3f}** [95 % {row['final_normalized_ci_low']:.2f}, "
        f"{row['final_normalized_ci_high']:.2f}; min {row['final_normalized_min']:.2f}, max {row['final_normalized_max']:.2f}] "
        f"over {row['seeds']} seeds (rank {rank} of {len(rows)}); mean after step 0 {row['curve_normalized_mean']:.3f}; "
        f"final return {row['final_return_mean']:.1f} (oracle {row['oracle_return']:.1f}, random {row['random_return']:.1f})"
    )
    if row["vs_reference"] is not None:
        text += f"; vs DAgger-Full **{row['vs_reference']:.2f}**"
    if row["steps_to_reach"] is None:
        text += "; normalised mean never >= 0.9"
    else:
        text += f"; normalised mean >= 0.9 first at step {row['steps_to_reach']}"
    return text + f"; feedback steps {row['feedback_steps_mean']:.0f}; {row['run_minutes']:.1f} run-minutes"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", required=True, choices=list(BUDGETS))
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--archs", nargs="+", default=["full"], choices=ARCHS)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2, help="local: processes; ray: CPUs of the local Ray")
    parser.add_argument("--backend", default="local", choices=("local", "ray"))
    parser.add_argument("--address", default=None, help="ray: the cluster to join")
    parser.add_argument("--steps", type=int, default=None, help="training steps per seed (default: the env's budget)")
    parser.add_argument("--eval-every", type=int, default=None, help="steps between evaluations (default: the env's)")
    parser.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="'FIELD = VALUE'",
        help="one more [base] line of the sweep spec, TOML (e.g. 'eval_episodes = 2'); repeatable",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="the sweep folder (default: $TMPDIR/studio-benchmarks/compare_ENV; with --record benchmarks/results/compare_ENV_sweep)",
    )
    parser.add_argument("--report-only", action="store_true", help="run nothing; report the sweep folder as it is")
    parser.add_argument("--record", action="store_true", help="append one row per configuration to benchmarks/results/records.md")
    args = parser.parse_args()
    steps, eval_every = BUDGETS[args.env]
    steps = args.steps or steps
    if steps is None and not args.report_only:
        parser.error(f"--env {args.env} has no default budget: give --steps")
    eval_every = args.eval_every or eval_every or max(1, (steps or 10) // 10)
    out = args.out or (
        RESULTS / f"compare_{args.env}_sweep" if args.record else Path(tempfile.gettempdir()) / "studio-benchmarks" / f"compare_{args.env}"
    )

    sweep_command = None
    if not args.report_only:
        out.mkdir(parents=True, exist_ok=True)
        spec = out / "compare.toml"
        spec.write_text(spec_text(args.env, args.methods, args.archs, steps, eval_every, args.seeds, args.first_seed, args.settings))
        sweep = ["sweep", _shown(spec), "--out", _shown(out), "--backend", args.backend]
        sweep += ["--address", args.address] if args.address else ["--workers", str(args.workers)]
        sweep_command = "studio " + shlex.join(sweep)
        print(sweep_command, flush=True)
        done = subprocess.run([*studio_command(), *sweep], cwd=ROOT)
        if done.returncode != 0:
            sys.exit(f"the sweep did not finish (exit {done.returncode}); rerun the same command to continue it")
    report = ["report", _shown(out)]
    print("studio " + shlex.join(report), flush=True)
    subprocess.run([*studio_command(), *report], cwd=ROOT, check=True, stdout=subprocess.DEVNULL)

    result = json.loads((out / "report" / "report.json").read_text())
    rows = result["rows"]
    benchmark = "python benchmarks/compare.py " + shlex.join(sys.argv[1:])
    link = _shown(out / "report")
    for row in rows:
        text = figures(row, rows)
        anchor = paper.anchor(row["env"], row["method"], row["arch"])
        print(f"{row['label']}: {text} | paper: {anchor}")
        if args.record:
            append_row(
                SECTION,
                HEADER,
                [
                    f"{datetime.now(UTC):%Y-%m-%d}",
                    f"`{benchmark}`" + (f"; the sweep: `{sweep_command}`" if sweep_command else ""),
                    machine(),
                    row["label"],
                    text,
                    anchor,
                    f"[table.md]({link}/table.md), [curves]({link}/{result['plots'][row['env']]})",
                ],
            )


if __name__ == "__main__":
    main()
