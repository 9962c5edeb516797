"""Robustness to a teacher's mistakes: does D-COACH or HG-DAgger suffer more from a wrong teacher?

    python benchmarks/robustness.py [--tasks mountaincar,pendulum] [--methods dcoach,hg_dagger]
        [--probs 0,0.1,0.2,0.3] [--models step,burst] [--burst-steps 20] [--seeds 5] [--no-stop]
        [--workers 2] [--out /tmp/studio-robustness] [--report-only] [--dry-run] [--record]

The paper (docs/method.md) argues that relative corrections are forgiving: a wrong D-COACH
sign is undone by the next right one, while an HG-DAgger demonstration that points the wrong way
stays in its dataset and keeps pulling the policy off. This grid measures it with studio's one
meaning of a mistake (an answer that points the wrong way; studio.teachers.simulated):

    task x method x error probability x mistake model    mountain car 2000 steps, pendulum 7000
    "stop erring"                                        mistakes only in the first half of the run
                                                         (--error-until-step steps/2): does the
                                                         method recover once its teacher is right?

The grid runs as `studio sweep`s at nice 19, one per task and kind of teacher (the same mistake
model and stop step; its grid: method x error probability x seeds), each written from its spec
OUT/<task>/<kind>.toml into the sweep folder OUT/<task>/<kind>/ (runs/NAME per seed, resumable:
finished runs are never redone; `studio report OUT/<task>/<kind>` draws its curves). A cell is one
configuration of a sweep, its seeds pooled. Folders of the older layout, one `studio simulate`
process per cell in OUT/<task>/<cell>/, are still read. Then:

    OUT/robustness.png   final normalised return against the error probability, one panel per task,
                         a line per method and mistake model with its min-max band across seeds
                         (dashed: the teacher stopped erring halfway)
    OUT/table.md         one row per cell: the final normalised return (mean [min, max]), at the
                         halfway point, mistakes and feedback steps per seed, wall time
    OUT/results.json     the same rows

benchmarks/results/records.md gains one row per task, method and mistake model only with --record.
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

BUDGETS = {"mountaincar": (2000, 250), "pendulum": (7000, 500)}  # steps, evaluated every
METHODS = ("dcoach", "hg_dagger")
MODELS = ("step", "burst")
SECTION = "Robustness to teacher mistakes (`benchmarks/robustness.py`)"
HEADER = [
    "date",
    "command",
    "machine",
    "task",
    "method",
    "mistakes",
    "final normalised by error probability (mean [min, max])",
    "mistakes per seed",
    "outputs",
]


@dataclass(frozen=True)
class Cell:
    """One `studio simulate` run of the grid."""

    task: str
    method: str
    model: str  # step or burst; p = 0 runs once, as "step"
    prob: float
    until: int | None  # the step the teacher stops erring at, None: never
    steps: int
    eval_every: int
    seeds: int
    burst_steps: float

    @property
    def name(self) -> str:
        stop = f"-until{self.until}" if self.until is not None else ""
        burst = f"{self.burst_steps:g}" if self.model == "burst" else ""
        return f"{self.method}-{self.model}{burst}-p{self.prob:g}{stop}"

    @property
    def series(self) -> str:
        """The plot line and table group the cell belongs to."""
        stop = ", stops erring halfway" if self.until is not None else ""
        return f"{self.method} {self.model}{stop}"

    @property
    def kind(self) -> str:
        """The sweep the cell runs in: every cell of a task with the same mistake model and stop step."""
        burst = f"{self.burst_steps:g}" if self.model == "burst" else ""
        return f"{self.model}{burst}" + (f"-until{self.until}" if self.until is not None else "")


def sweep_spec(cells: list[Cell]) -> str:
    """The `studio sweep` spec (TOML) of one task's cells of one kind: method x error probability x seeds."""
    first = cells[0]
    lines = [
        "# written by benchmarks/robustness.py",
        "[base]",
        f"env = {json.dumps(first.task)}",
        f"steps = {first.steps}",
        f"eval_every = {first.eval_every}",
        f"teacher.error_model = {json.dumps(first.model)}",
    ]
    if first.model == "burst":
        lines.append(f"teacher.error_burst_steps = {first.burst_steps!r}")
    if first.until is not None:
        lines.append(f"teacher.error_until_step = {first.until}")
    methods = list(dict.fromkeys(c.method for c in cells))
    probs = sorted({c.prob for c in cells})
    lines += ["", "[grid]", f"method = {json.dumps(methods)}", f"teacher.error_prob = {json.dumps(probs)}", f"seeds = {first.seeds}"]
    return "\n".join(lines) + "\n"


def sweeps(cells: list[Cell]) -> dict[tuple[str, str], list[Cell]]:
    """The cells by (task, kind): one sweep each."""
    groups: dict[tuple[str, str], list[Cell]] = {}
    for cell in cells:
        groups.setdefault((cell.task, cell.kind), []).append(cell)
    return groups


def sweep_command(spec: Path, out: Path, workers: int) -> list[str]:
    return ["sweep", str(spec), "--out", str(out), "--workers", str(workers), "--quiet"]


def run_sweeps(cells: list[Cell], root: Path, workers: int) -> list[str]:
    """Run each (task, kind) sweep at nice 19, one after the other; returns the ones that failed."""
    failed = []
    for (task, kind), group in sweeps(cells).items():
        spec, out = root / task / f"{kind}.toml", root / task / kind
        spec.parent.mkdir(parents=True, exist_ok=True)
        spec.write_text(sweep_spec(group))
        argv = [*studio_command(), *sweep_command(spec, out, workers)]
        print(f"start {task}/{kind}: studio {shlex.join(argv[len(studio_command()) :])}", flush=True)
        if subprocess.run(argv, cwd=ROOT, preexec_fn=lambda: os.nice(19)).returncode != 0:
            failed.append(f"{task}/{kind}")
    return failed


def grid(
    tasks: list[str],
    methods: list[str],
    probs: list[float],
    models: list[str],
    *,
    seeds: int,
    burst_steps: float,
    stop: bool,
    steps: dict[str, int],
) -> list[Cell]:
    """Every cell: p = 0 once per task and method, each p > 0 per model, and the stop-erring twins."""
    cells = []
    for task in tasks:
        total, every = steps.get(task, BUDGETS[task][0]), BUDGETS[task][1]
        every = min(every, total)
        for method in methods:
            make = lambda model, p, until=None: Cell(task, method, model, p, until, total, every, seeds, burst_steps)  # noqa: E731
            if 0 in probs:
                cells.append(make("step", 0.0))
            for model in models:
                cells += [make(model, p) for p in probs if p > 0]
                if stop:
                    cells += [make(model, p, total // 2) for p in probs if p > 0]
    return cells


def _done(cell: Cell, summary: dict, seeds: int | None = None) -> bool:
    """Whether ``summary`` is of this cell's run (same steps, seeds and mistakes; ``seeds``: a sweep run's one)."""
    teacher = summary["config"]["teacher"]
    return (
        summary["steps"] == cell.steps
        and len(summary["seeds"]) == (seeds or cell.seeds)
        and summary["method"] == cell.method
        and teacher["error_prob"] == cell.prob
        and teacher.get("error_until_step") == cell.until
        and teacher.get("error_model", "step") == cell.model
        and (cell.model != "burst" or teacher.get("error_burst_steps") == cell.burst_steps)
    )


def _swept(cell: Cell, root: Path) -> list[dict]:
    """The summaries of the cell's finished runs in its sweep folder (one per seed), in seed order."""
    folder = root / cell.task / cell.kind
    if not (folder / "sweep.json").is_file():
        return []
    from studio.core.errors import StudioError
    from studio.sweep.report import load_sweep  # reads summary.json files: no torch

    try:
        configurations = load_sweep(folder)
    except StudioError:  # no run finished yet
        return []
    for c in configurations:
        if c.method == cell.method and c.point.get("teacher.error_prob") == cell.prob:
            return [s for s in c.summaries if _done(cell, s, seeds=1)]
    return []


def row_of(cell: Cell, root: Path) -> dict | None:
    """The cell's figures: its sweep's finished seeds pooled, else the older layout's summary.json
    (None when neither has it)."""
    summaries = _swept(cell, root)
    if summaries:
        seeds = len(summaries)
        finals = [s["curve"][-1]["normalized_mean"] for s in summaries]
        halves = [[p for p in s["curve"] if p["step"] <= cell.steps // 2][-1] for s in summaries]
        mean = lambda key: sum(s[key] for s in summaries) / seeds  # noqa: E731
        return {
            **asdict(cell),
            "seeds": seeds,
            "cell": cell.name,
            "series": cell.series,
            "final_normalized_mean": sum(finals) / seeds,
            "final_normalized_min": min(finals),
            "final_normalized_max": max(finals),
            "half_step": halves[0]["step"],
            "half_normalized_mean": sum(h["normalized_mean"] for h in halves) / seeds,
            "mistakes_mean": sum(s.get("mistakes_mean", 0.0) for s in summaries) / seeds,
            "feedback_steps_mean": mean("feedback_steps_mean"),
            "wall_minutes": sum(s["wall_seconds"] for s in summaries) / 60,
            "steps_per_second": mean("steps_per_second"),
            "seed_minutes": sum(s["steps"] / s["steps_per_second"] for s in summaries) / seeds / 60,
        }
    out = root / cell.task / cell.name
    try:
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if not _done(cell, summary):
        return None
    final = summary["curve"][-1]
    half = [p for p in summary["curve"] if p["step"] <= cell.steps // 2][-1]
    return {
        **asdict(cell),
        "cell": cell.name,
        "series": cell.series,
        "final_normalized_mean": final["normalized_mean"],
        "final_normalized_min": final["normalized_min"],
        "final_normalized_max": final["normalized_max"],
        "half_step": half["step"],
        "half_normalized_mean": half["normalized_mean"],
        "mistakes_mean": summary.get("mistakes_mean", 0.0),
        "feedback_steps_mean": summary["feedback_steps_mean"],
        "wall_minutes": summary["wall_seconds"] / 60,
        "steps_per_second": summary["steps_per_second"],
        "seed_minutes": summary["steps"] / summary["steps_per_second"] / 60,
    }


def _series_points(rows: list[dict], task: str, series: str, method: str) -> list[dict]:
    """A line's points by error probability; every line starts from its method's p = 0 run."""
    zero = [r for r in rows if r["task"] == task and r["method"] == method and r["prob"] == 0]
    points = [r for r in rows if r["task"] == task and r["series"] == series and r["prob"] > 0]
    return sorted(zero + points, key=lambda r: r["prob"]) if points else zero


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(dict.fromkeys(r["task"] for r in rows))
    fig, axes = plt.subplots(1, len(tasks), figsize=(6.2 * len(tasks), 4.2), dpi=120, squeeze=False)
    colours = {"dcoach": "tab:blue", "hg_dagger": "tab:orange"}
    for ax, task in zip(axes[0], tasks):
        for series in dict.fromkeys(r["series"] for r in rows if r["task"] == task and r["prob"] > 0):
            method = series.split()[0]
            points = _series_points(rows, task, series, method)
            x = [p["prob"] for p in points]
            style = "--" if "stops" in series else (":" if " burst" in series else "-")
            seeds = points[0]["seeds"]
            ax.plot(
                x,
                [p["final_normalized_mean"] for p in points],
                style,
                marker="o",
                color=colours.get(method),
                lw=1.8,
                label=f"{series} ({seeds} seeds)",
            )
            ax.fill_between(
                x,
                [p["final_normalized_min"] for p in points],
                [p["final_normalized_max"] for p in points],
                color=colours.get(method),
                alpha=0.12,
            )
        if not any(r["task"] == task and r["prob"] > 0 for r in rows):  # only p = 0 ran
            for r in (r for r in rows if r["task"] == task):
                ax.errorbar([0], [r["final_normalized_mean"]], fmt="o", color=colours.get(r["method"]), label=r["series"])
        ax.axhline(1.0, color="tab:green", ls="--", lw=1, label="oracle teacher")
        ax.axhline(0.0, color="tab:gray", ls=":", lw=1, label="random policy")
        steps = next(r["steps"] for r in rows if r["task"] == task)
        ax.set_title(f"{task}, {steps} steps")
        ax.set_xlabel("error probability (long-run fraction of answers that point the wrong way)")
        ax.set_ylabel("final normalised return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def table(rows: list[dict]) -> str:
    lines = [
        "| task | method | mistakes | error prob | stops at | final normalised mean [min, max] | at the halfway step "
        "| mistakes / seed | feedback steps / seed | minutes / seed |",
        "|" + "---|" * 10,
    ]
    for r in rows:
        model = f"{r['model']} (L {r['burst_steps']:g})" if r["model"] == "burst" else r["model"]
        until = "-" if r["until"] is None else r["until"]
        lines.append(
            f"| {r['task']} | {r['method']} | {model} | {r['prob']:g} | {until} "
            f"| **{r['final_normalized_mean']:.3f}** [{r['final_normalized_min']:.2f}, {r['final_normalized_max']:.2f}] "
            f"| {r['half_normalized_mean']:.3f} (step {r['half_step']}) | {r['mistakes_mean']:.0f} | {r['feedback_steps_mean']:.0f} "
            f"| {r['seed_minutes']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def record(rows: list[dict], command: str, out: Path) -> None:
    """One benchmarks/results/records.md row per task, method and mistake model (p = 0 in every one)."""
    date, host = f"{datetime.now(UTC):%Y-%m-%d}", machine()
    for task in dict.fromkeys(r["task"] for r in rows):
        for series in dict.fromkeys(r["series"] for r in rows if r["task"] == task and r["prob"] > 0):
            points = _series_points(rows, task, series, series.split()[0])
            figures = "; ".join(
                f"p {p['prob']:g}: **{p['final_normalized_mean']:.3f}** [{p['final_normalized_min']:.2f}, {p['final_normalized_max']:.2f}]"
                for p in points
            )
            mistakes = ", ".join(f"{p['mistakes_mean']:.0f}" for p in points)
            append_row(
                SECTION,
                HEADER,
                [
                    date,
                    f"`{command}`",
                    host,
                    f"{task}, {points[0]['steps']} steps, {points[0]['seeds']} seeds",
                    series.split()[0],
                    " ".join(series.split()[1:]),
                    figures,
                    mistakes,
                    f"{out}/table.md, {out}/robustness.png",
                ],
            )


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def _names(allowed):
    def parse(text: str) -> list[str]:
        names = [v.strip() for v in text.split(",") if v.strip()]
        unknown = [n for n in names if n not in allowed]
        if unknown or not names:
            raise argparse.ArgumentTypeError(f"choose from {', '.join(allowed)} (comma-separated), got {text!r}")
        return names

    return parse


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--tasks", type=_names(tuple(BUDGETS)), default=list(BUDGETS), help="comma-separated")
    parser.add_argument("--methods", type=_names(METHODS), default=list(METHODS), help="comma-separated")
    parser.add_argument("--probs", type=_floats, default=[0.0, 0.1, 0.2, 0.3], help="error probabilities, comma-separated")
    parser.add_argument("--models", type=_names(MODELS), default=list(MODELS), help="mistake models, comma-separated")
    parser.add_argument("--burst-steps", type=float, default=20.0, help="mean run length of the burst model (steps)")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=None, help="override every task's budget (for a quick look)")
    parser.add_argument("--no-stop", action="store_true", help="skip the cells whose teacher stops erring halfway")
    parser.add_argument("--workers", type=int, default=2, help="each sweep's parallel runs (at nice 19)")
    parser.add_argument("--out", type=Path, default=Path("/tmp/studio-robustness"))
    parser.add_argument("--report-only", action="store_true", help="run nothing; plot and tabulate what OUT holds")
    parser.add_argument("--dry-run", action="store_true", help="print the grid's commands and run nothing")
    parser.add_argument("--record", action="store_true", help="append the figures to benchmarks/results/records.md")
    args = parser.parse_args(argv)
    if not args.probs or any(not 0 <= p < 1 for p in args.probs):
        parser.error(f"--probs must lie in [0, 1), got {args.probs}")
    if args.seeds < 1 or args.workers < 1:
        parser.error("--seeds and --workers must be >= 1")
    steps = {task: args.steps for task in BUDGETS} if args.steps else {}
    cells = grid(
        args.tasks,
        args.methods,
        sorted(set(args.probs)),
        args.models,
        seeds=args.seeds,
        burst_steps=args.burst_steps,
        stop=not args.no_stop,
        steps=steps,
    )
    root = args.out.resolve()
    if args.dry_run:
        for (task, kind), group in sweeps(cells).items():
            spec, out = root / task / f"{kind}.toml", root / task / kind
            print(f"# {spec}\n{sweep_spec(group)}nice -n 19 studio {shlex.join(sweep_command(spec, out, args.workers))}\n")
        return 0
    failed = [] if args.report_only else run_sweeps(cells, root, args.workers)
    rows = [row for cell in cells if (row := row_of(cell, root)) is not None]
    if not rows:
        print(f"no finished cells under {root}", file=sys.stderr)
        return 1
    root.mkdir(parents=True, exist_ok=True)
    plot(rows, root / "robustness.png")
    text = table(rows)
    (root / "table.md").write_text(text)
    (root / "results.json").write_text(json.dumps({"command": sys.argv, "rows": rows}, indent=2) + "\n")
    print(text)
    print(f"wrote {root}/robustness.png, table.md, results.json")
    if args.record:
        record(rows, "python benchmarks/robustness.py " + shlex.join(sys.argv[1:] if argv is None else argv), root)
    if failed:
        print(f"{len(failed)} sweep(s) had failed runs: {', '.join(failed)} (their failures/ folders say why)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
