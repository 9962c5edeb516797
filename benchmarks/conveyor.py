"""The orange selector in stages: does the second sub-task profit from the world model of the first?

    python benchmarks/conveyor.py [--stages orange:6000,pear:3000] [--seeds 5] [--workers 2]
        [--eval-every 250] [--out /tmp/studio-conveyor] [--report-only] [--dry-run] [--record]

The paper (supplement, section 2) teaches the orange selector in two stages: first the end
effector's position across the belt (with it held low, no pears), then a second controller that
lifts it over pears, which "reuses the world model learned in the first". studio's stages
(studio.envs.stages) do the same, and this grid compares, with D-COACH and the simulated teacher:

    full / carry    the LSTM world model, carried over to the pear stage (the paper)
    mless / carry   the memoryless autoencoder: an object crosses the working line 1.5 s after it
                    leaves the camera's view, so a memoryless policy cannot time it
    full / reset    the world model and its optimiser re-initialised at the switch: what carrying
                    it over saves

Each cell is one `studio simulate` process (its seeds one after the other), at most --workers at a
time, each at nice 19, written to OUT/<cell>/ (summary.json, curves, the run's log); a cell whose
summary.json already holds its settings is not run again. Reported per cell, from summary.json's
``stages`` (each stage's end, the seeds' mean) and its mean curve:

    orange rate at the end of stage 1; orange and pear rates at the end of stage 2; steps into
    stage 2 until the mean pear rejection rate first reaches 0.95 (None: not within the stage)

OUT/table.md and OUT/results.json hold the rows; benchmarks/results/records.md gains one row per cell only with --record.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from cells import run_cells  # noqa: E402
from record import append_row, machine  # noqa: E402

CELLS = (("full", "carry"), ("mless", "carry"), ("full", "reset"))
PEAR_TARGET = 0.95
SECTION = "Conveyor in stages (`benchmarks/conveyor.py`)"
HEADER = [
    "date",
    "command",
    "machine",
    "arch",
    "world model at the switch",
    "stages",
    "orange rate, end of stage 1",
    "orange rate, end of stage 2",
    "pear rate, end of stage 2",
    f"steps into stage 2 to pear rate >= {PEAR_TARGET}",
    "outputs",
]


@dataclass(frozen=True)
class Cell:
    """One `studio simulate` run of the grid."""

    arch: str
    world_model: str
    stages: str
    seeds: int
    eval_every: int
    eval_episodes: int

    @property
    def name(self) -> str:
        return f"dcoach-{self.arch}-{self.world_model}"

    def simulate_args(self, out: Path) -> list[str]:
        return [
            "simulate",
            "--env",
            "conveyor",
            "--method",
            "dcoach",
            "--arch",
            self.arch,
            "--stages",
            self.stages,
            "--stage-world-model",
            self.world_model,
            "--eval-every",
            str(self.eval_every),
            "--eval-episodes",
            str(self.eval_episodes),
            "--seeds",
            str(self.seeds),
            "--workers",
            "1",
            "--out",
            str(out),
            "--quiet",
        ]


def _summary(cell: Cell, out: Path) -> dict | None:
    """The cell's summary.json if it holds this cell's finished run."""
    try:
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    curriculum = summary["config"].get("curriculum") or {}
    stages = ",".join(f"{name}:{steps}" for name, steps in curriculum.get("stages", []))
    same = (
        summary["arch"] == cell.arch
        and len(summary["seeds"]) == cell.seeds
        and stages == cell.stages
        and curriculum.get("world_model") == cell.world_model
        and summary["eval_every"] == cell.eval_every
        and summary["eval_episodes"] == cell.eval_episodes
    )
    return summary if same else None


def steps_to_pear_target(summary: dict) -> int | None:
    """Steps after stage 2 began until the seeds' mean pear rejection rate first reached PEAR_TARGET."""
    second = summary["stages"][1]
    start, end = second["start_step"], second["start_step"] + second["steps"]
    for point in summary["curve"]:
        rate = point.get("pear_rejection_rate")
        if start < point["step"] <= end and rate is not None and rate >= PEAR_TARGET:
            return point["step"] - start
    return None


def row_of(cell: Cell, out: Path) -> dict | None:
    summary = _summary(cell, out)
    if summary is None:
        return None
    first, second = (stage["end"] or {} for stage in summary["stages"][:2])
    return {
        **asdict(cell),
        "cell": cell.name,
        "orange_end_1": first.get("orange_selection_rate"),
        "orange_end_2": second.get("orange_selection_rate"),
        "pear_end_2": second.get("pear_rejection_rate"),
        "steps_to_pear": steps_to_pear_target(summary),
        "wall_minutes": summary["wall_seconds"] / 60,
        "seed_minutes": summary["steps"] / summary["steps_per_second"] / 60,
    }


def _rate(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def table(rows: list[dict]) -> str:
    lines = [
        "| arch | world model | orange, end of stage 1 | orange, end of stage 2 | pear, end of stage 2 "
        f"| steps into stage 2 to pear >= {PEAR_TARGET} | minutes / seed |",
        "|" + "---|" * 7,
    ]
    for r in rows:
        lines.append(
            f"| {r['arch']} | {r['world_model']} | {_rate(r['orange_end_1'])} | {_rate(r['orange_end_2'])} "
            f"| {_rate(r['pear_end_2'])} | {r['steps_to_pear'] if r['steps_to_pear'] is not None else 'not reached'} "
            f"| {r['seed_minutes']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def record(rows: list[dict], command: str, out: Path) -> None:
    date, host = f"{datetime.now(UTC):%Y-%m-%d}", machine()
    for r in rows:
        append_row(
            SECTION,
            HEADER,
            [
                date,
                f"`{command}`",
                host,
                r["arch"],
                r["world_model"],
                f"{r['stages']}, {r['seeds']} seeds",
                _rate(r["orange_end_1"]),
                _rate(r["orange_end_2"]),
                _rate(r["pear_end_2"]),
                str(r["steps_to_pear"] or "not reached"),
                f"{out}/table.md",
            ],
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--stages", default="orange:6000,pear:3000", help="simulate's --stages")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--eval-every", type=int, default=250, help="steps between evaluations (the resolution of steps-to-0.95)")
    parser.add_argument("--eval-episodes", type=int, default=3, help="episodes per evaluation (600 steps each)")
    parser.add_argument("--workers", type=int, default=2, help="simulate processes at a time (each at nice 19)")
    parser.add_argument("--out", type=Path, default=Path("/tmp/studio-conveyor"))
    parser.add_argument("--report-only", action="store_true", help="run nothing; tabulate what OUT holds")
    parser.add_argument("--dry-run", action="store_true", help="print the grid's commands and run nothing")
    parser.add_argument("--record", action="store_true", help="append the figures to benchmarks/results/records.md")
    args = parser.parse_args(argv)
    if min(args.seeds, args.workers, args.eval_every, args.eval_episodes) < 1:
        parser.error("--seeds, --workers, --eval-every and --eval-episodes must be >= 1")
    cells = [Cell(arch, world_model, args.stages, args.seeds, args.eval_every, args.eval_episodes) for arch, world_model in CELLS]
    root = args.out.resolve()
    if args.dry_run:
        for cell in cells:
            print("nice -n 19 studio " + shlex.join(cell.simulate_args(root / cell.name)))
        return 0
    failed = (
        []
        if args.report_only
        else run_cells(cells, folder=lambda c: root / c.name, done=lambda c, out: _summary(c, out) is not None, workers=args.workers)
    )
    rows = [row for cell in cells if (row := row_of(cell, root / cell.name)) is not None]
    if not rows:
        print(f"no finished cells under {root}", file=sys.stderr)
        return 1
    text = table(rows)
    (root / "table.md").write_text(text)
    (root / "results.json").write_text(json.dumps({"command": sys.argv, "rows": rows}, indent=2) + "\n")
    print(text)
    print(f"wrote {root}/table.md, results.json")
    if args.record:
        record(rows, "python benchmarks/conveyor.py " + shlex.join(sys.argv[1:] if argv is None else argv), root)
    if failed:
        print(f"{len(failed)} cell(s) failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
