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

The grid runs as two `studio sweep`s at nice 19, one per world model at the switch (carry: arch
full and mless; reset: full), each written from its spec OUT/<world model>.toml into the sweep
folder OUT/<world model>/ (runs/NAME, one seed each, --workers at a time; resumable: finished runs
are never redone; `studio report OUT/carry` draws its curves). A cell is one configuration of a
sweep, its finished seeds pooled. Reported per cell, from its runs' summary.json ``stages`` (each
stage's end) and curves, the seeds' mean:

    orange rate at the end of stage 1; orange and pear rates at the end of stage 2; steps into
    stage 2 until the seeds' mean pear rejection rate first reaches 0.95 (None: not within the stage)

OUT/table.md and OUT/results.json hold the rows; benchmarks/results/records.md gains one row per cell only with --record.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from learning import studio_command  # noqa: E402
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
    """One configuration of the grid: D-COACH on the conveyor in stages, every seed of it."""

    arch: str
    world_model: str
    stages: str
    seeds: int
    eval_every: int
    eval_episodes: int

    @property
    def name(self) -> str:
        return f"dcoach-{self.arch}-{self.world_model}"


def sweep_spec(cells: list[Cell]) -> str:
    """The `studio sweep` spec (TOML) of the cells with one world model at the switch: arch x seeds."""
    first = cells[0]
    lines = [
        "# written by benchmarks/conveyor.py",
        "[base]",
        'env = "conveyor"',
        'method = "dcoach"',
        f"stages = {json.dumps(first.stages)}  # simulate's --stages; the runs' steps are their sum",
        f"curriculum.world_model = {json.dumps(first.world_model)}  # --stage-world-model",
        f"eval_every = {first.eval_every}",
        f"eval_episodes = {first.eval_episodes}",
        "world_model.rest_after = 0  # recorded before learning rested when the teacher is quiet",
        "",
        "[grid]",
        f"arch = {json.dumps([c.arch for c in cells])}",
        f"seeds = {first.seeds}",
    ]
    return "\n".join(lines) + "\n"


def sweeps(cells: list[Cell]) -> dict[str, list[Cell]]:
    """The cells by world model at the switch: one sweep each."""
    groups: dict[str, list[Cell]] = {}
    for cell in cells:
        groups.setdefault(cell.world_model, []).append(cell)
    return groups


def sweep_command(spec: Path, out: Path, workers: int) -> list[str]:
    return ["sweep", str(spec), "--out", str(out), "--workers", str(workers), "--quiet"]


def run_sweeps(cells: list[Cell], root: Path, workers: int) -> list[str]:
    """Run each sweep at nice 19, one after the other; returns the ones with failed runs."""
    root.mkdir(parents=True, exist_ok=True)
    failed = []
    for kind, group in sweeps(cells).items():
        spec, out = root / f"{kind}.toml", root / kind
        spec.write_text(sweep_spec(group))
        argv = [*studio_command(), *sweep_command(spec, out, workers)]
        print(f"start {kind}: studio {shlex.join(argv[len(studio_command()) :])}", flush=True)
        if subprocess.run(argv, cwd=ROOT, preexec_fn=lambda: os.nice(19)).returncode != 0:
            failed.append(kind)
    return failed


def _summaries(cell: Cell, root: Path) -> list[dict]:
    """The summaries of the cell's finished runs (one seed each), in seed order: the runs its sweep
    spec plans, so a folder's runs of other settings are not counted."""
    from studio.sweep import RUN_FILE, RUNS, parse_spec, plan  # no torch

    folder = root / cell.world_model
    summaries = []
    for run in plan(parse_spec(sweep_spec([cell]), root / f"{cell.world_model}.toml")):  # a run's name is its config's
        done = folder / RUNS / run.name
        if (done / RUN_FILE).is_file():
            summaries.append(json.loads((done / "summary.json").read_text()))
    return summaries


def _mean(values: list) -> float | None:
    """The seeds' mean; None where a seed has no value (a rate that stage does not measure)."""
    return None if not values or None in values else sum(values) / len(values)


def steps_to_pear_target(summaries: list[dict]) -> int | None:
    """Steps after stage 2 began until the seeds' mean pear rejection rate first reached PEAR_TARGET."""
    second = summaries[0]["stages"][1]
    start, end = second["start_step"], second["start_step"] + second["steps"]
    for points in zip(*(s["curve"] for s in summaries)):
        step = points[0]["step"]
        rate = _mean([p.get("pear_rejection_rate") for p in points])
        if start < step <= end and rate is not None and rate >= PEAR_TARGET:
            return step - start
    return None


def row_of(cell: Cell, root: Path) -> dict | None:
    """The cell's figures, its finished seeds pooled (None before any finished)."""
    summaries = _summaries(cell, root)
    if not summaries:
        return None
    ends = [[stage["end"] or {} for stage in s["stages"][:2]] for s in summaries]
    rate = lambda stage, key: _mean([end[stage].get(key) for end in ends])  # noqa: E731
    return {
        **asdict(cell),
        "seeds_finished": len(summaries),
        "cell": cell.name,
        "orange_end_1": rate(0, "orange_selection_rate"),
        "orange_end_2": rate(1, "orange_selection_rate"),
        "pear_end_2": rate(1, "pear_rejection_rate"),
        "steps_to_pear": steps_to_pear_target(summaries),
        "wall_minutes": sum(s["wall_seconds"] for s in summaries) / 60,
        "seed_minutes": sum(s["steps"] / s["steps_per_second"] for s in summaries) / len(summaries) / 60,
    }


def _rate(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def _seeds(r: dict) -> str:
    return str(r["seeds"]) if r["seeds_finished"] == r["seeds"] else f"{r['seeds_finished']} of {r['seeds']}"


def table(rows: list[dict]) -> str:
    lines = [
        "| arch | world model | seeds | orange, end of stage 1 | orange, end of stage 2 | pear, end of stage 2 "
        f"| steps into stage 2 to pear >= {PEAR_TARGET} | minutes / seed |",
        "|" + "---|" * 8,
    ]
    for r in rows:
        lines.append(
            f"| {r['arch']} | {r['world_model']} | {_seeds(r)} | {_rate(r['orange_end_1'])} | {_rate(r['orange_end_2'])} "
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
                f"{r['stages']}, {_seeds(r)} seeds",
                _rate(r["orange_end_1"]),
                _rate(r["orange_end_2"]),
                _rate(r["pear_end_2"]),
                str(r["steps_to_pear"] or "not reached"),
                f"{out}/table.md",
            ],
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--stages", default="orange:6000,pear:3000", help="simulate's --stages (two stages: orange, then pear)")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--eval-every", type=int, default=250, help="steps between evaluations (the resolution of steps-to-0.95)")
    parser.add_argument("--eval-episodes", type=int, default=3, help="episodes per evaluation (600 steps each)")
    parser.add_argument("--workers", type=int, default=2, help="each sweep's parallel runs (at nice 19)")
    parser.add_argument("--out", type=Path, default=Path("/tmp/studio-conveyor"))
    parser.add_argument("--report-only", action="store_true", help="run nothing; tabulate what OUT holds")
    parser.add_argument("--dry-run", action="store_true", help="print the sweeps' specs and commands and run nothing")
    parser.add_argument("--record", action="store_true", help="append the figures to benchmarks/results/records.md")
    args = parser.parse_args(argv)
    if min(args.seeds, args.workers, args.eval_every, args.eval_episodes) < 1:
        parser.error("--seeds, --workers, --eval-every and --eval-episodes must be >= 1")
    if len(args.stages.split(",")) != 2:
        parser.error(f"--stages: give the two stages, NAME:STEPS,NAME:STEPS (e.g. orange:6000,pear:3000), got {args.stages!r}")
    cells = [Cell(arch, world_model, args.stages, args.seeds, args.eval_every, args.eval_episodes) for arch, world_model in CELLS]
    root = args.out.resolve()
    from studio.core.errors import StudioError
    from studio.sweep import check_environments, parse_spec, plan

    try:  # what the sweeps would refuse (a bad --stages, a stage the conveyor lacks), before anything runs
        for kind, group in sweeps(cells).items():
            spec = parse_spec(sweep_spec(group), root / f"{kind}.toml")
            check_environments(spec, plan(spec))
    except StudioError as exc:
        parser.error(str(exc))
    if args.dry_run:
        for kind, group in sweeps(cells).items():
            spec, out = root / f"{kind}.toml", root / kind
            print(f"# {spec}\n{sweep_spec(group)}nice -n 19 studio {shlex.join(sweep_command(spec, out, args.workers))}\n")
        return 0
    failed = [] if args.report_only else run_sweeps(cells, root, args.workers)
    rows = [row for cell in cells if (row := row_of(cell, root)) is not None]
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
        print(f"{len(failed)} sweep(s) had failed runs: {', '.join(failed)} (their failures/ folders say why)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
