"""Warm start: does a world model pretrained without a teacher save teaching? Cold vs warm, per task.

    python benchmarks/diagnostics/warm_start.py [--seeds 5] [--first-seed 0] [--steps 7000] [--eval-every 250]
        [--pretrain-steps 7000] [--pretrain-seed 0] [--carracing STEPS] [--workers 2] [--out DIR]
        [--dry-run] [--record]

Per task (pendulum, and car racing with --carracing STEPS) it runs three commands, each at nice 19:

    studio pretrain --env T ...                        -> OUT/T/networks/world-model.pt (no teacher, random exploration)
    studio simulate --env T --method dcoach ...        -> OUT/T/cold (the paper: the world model from nothing)
    studio simulate ... --world-model OUT/T/networks/world-model.pt -> OUT/T/warm (the same seeds, the world model from the file)

and reports, for cold and warm, the first evaluation step where the mean normalised return over
the seeds reaches 0.8 (``studio.results.report.steps_to_reach``), the corrections (feedback steps, mean
over seeds) given by then, the same step per seed (curves.csv), the final normalised return and
the curve's mean. A finished command whose outputs exist is not run again (OUT/T/commands.json
holds what ran), so a cut-short run continues. Pretraining costs no teacher time, only CPU.

It writes outside the repo (OUT defaults to $TMPDIR/studio-benchmarks/warm_start) unless asked to
record: --record puts OUT under benchmarks/results/warm_start and appends one row per task to
benchmarks/results/records.md. --dry-run prints the commands and runs nothing.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shlex
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

from learning import RESULTS, studio_command  # noqa: E402
from record import append_row, machine  # noqa: E402

SECTION = "Warm start: a world model pretrained without a teacher (issue 13, an extension)"
HEADER = ["date", "command", "machine", "task", "cold", "warm", "pretrained world model", "runs"]
THRESHOLD = 0.8  # the normalised mean that counts as taught
NICE = ["nice", "-n", "19"]


def _shown(path: Path) -> str:
    """A path as the printed commands give it: relative inside the repo, absolute outside."""
    path = path.resolve()
    return os.path.relpath(path, ROOT) if path.is_relative_to(ROOT) else str(path)


def plan(task: str, steps: int, args, out: Path) -> list[tuple[str, list[str], Path]]:
    """(name, studio arguments, the file that shows it finished) of the task's three commands."""
    folder = out / task
    model = folder / "networks" / "world-model.pt"  # networks/: kept out of git under benchmarks/results
    eval_every = args.eval_every if task == "pendulum" else max(1, steps // 10)
    simulate = [
        "simulate",
        "--env",
        task,
        "--method",
        "dcoach",
        "--steps",
        str(steps),
        "--eval-every",
        str(eval_every),
        "--seeds",
        str(args.seeds),
        "--first-seed",
        str(args.first_seed),
        "--workers",
        str(args.workers),
        "--quiet",
    ]
    return [
        (
            "pretrain",
            [
                "pretrain",
                "--env",
                task,
                "--steps",
                str(args.pretrain_steps),
                "--seed",
                str(args.pretrain_seed),
                "--out",
                _shown(model),
                "--quiet",
            ],
            model,
        ),
        ("cold", [*simulate, "--out", _shown(folder / "cold")], folder / "cold" / "summary.json"),
        ("warm", [*simulate, "--world-model", _shown(model), "--out", _shown(folder / "warm")], folder / "warm" / "summary.json"),
    ]


def run_task(task: str, commands: list[tuple[str, list[str], Path]], folder: Path) -> None:
    """Run the commands not already finished with the same arguments (warm again whenever the
    world model it starts from was made again)."""
    folder.mkdir(parents=True, exist_ok=True)
    ran_file = folder / "commands.json"
    ran = json.loads(ran_file.read_text()) if ran_file.exists() else {}
    pretrained_now = False
    for name, arguments, done in commands:
        if done.exists() and ran.get(name) == arguments and not (name == "warm" and pretrained_now):
            print(f"{task} {name}: done already ({_shown(done)})", flush=True)
            continue
        print(f"{task} {name}: nice -n 19 studio {shlex.join(arguments)}", flush=True)
        started = time.perf_counter()
        finished = subprocess.run([*NICE, *studio_command(), *arguments], cwd=ROOT)
        if finished.returncode != 0:
            sys.exit(f"{task} {name} failed (exit {finished.returncode}); rerun the same command to continue")
        ran[name] = arguments
        pretrained_now = pretrained_now or name == "pretrain"
        ran_file.write_text(json.dumps(ran, indent=2) + "\n")
        print(f"{task} {name}: {(time.perf_counter() - started) / 60:.1f} min", flush=True)


def per_seed_steps(run: Path, summary: dict, threshold: float = THRESHOLD) -> list[int | None]:
    """Each seed's first evaluation step with a normalised return >= threshold (curves.csv)."""
    first: dict[int, int | None] = {seed: None for seed in summary["seeds"]}
    with open(run / "curves.csv", newline="") as f:
        for row in csv.DictReader(f):
            seed, step = int(row["seed"]), int(row["step"])
            if first.get(seed) is None and float(row["normalized"]) >= threshold:
                first[seed] = step
    return [first[seed] for seed in summary["seeds"]]


def figures(run: Path) -> dict:
    """A simulate run's steps and corrections to reach the threshold, and its end figures."""
    from studio.results.report import curve_mean, steps_to_reach

    summary = json.loads((run / "summary.json").read_text())
    reached = steps_to_reach(summary, THRESHOLD)
    point = next((p for p in summary["curve"] if p["step"] == reached), None)
    return {
        "steps_to_reach": reached,
        "feedback_to_reach": point.get("feedback_steps_mean") if point else None,
        "per_seed": per_seed_steps(run, summary),
        "final": summary["final_normalized_mean"],
        "curve_mean": curve_mean(summary),
        "feedback": summary["feedback_steps_mean"],
        "minutes": summary["wall_seconds"] / 60,
        "world_model_init": summary.get("world_model_init"),
    }


def describe(row: dict) -> str:
    if row["steps_to_reach"] is None:
        reach = f"mean never >= {THRESHOLD}"
    else:
        corrections = "" if row["feedback_to_reach"] is None else f" after **{row['feedback_to_reach']:.0f}** corrections"
        reach = f"mean >= {THRESHOLD} first at step **{row['steps_to_reach']}**{corrections}"
    seeds = ", ".join("never" if s is None else str(s) for s in row["per_seed"])
    return (
        f"{reach} (per seed: {seeds}); final normalised {row['final']:.3f}, curve mean {row['curve_mean']:.3f}; "
        f"{row['feedback']:.0f} corrections in all; {row['minutes']:.1f} min"
    )


def pretrained(model: Path) -> str:
    import torch

    saved = torch.load(model, map_location="cpu", weights_only=True)
    q = saved["quality"]
    return (
        f"{saved['steps']} steps of {saved['noise']['kind']} exploration, {saved['wm_updates']} iterations; held-out "
        f"next-frame MSE {q['wm_eval_loss']:.5f} (untrained {q['untrained_wm_eval_loss']:.5f}, copy the frame "
        f"{q['copy_eval_loss']:.5f})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=7000, help="pendulum: training steps per seed (the paper's budget)")
    parser.add_argument("--eval-every", type=int, default=250, help="pendulum: steps between evaluations")
    parser.add_argument("--pretrain-steps", type=int, default=7000, help="exploration steps of `studio pretrain`")
    parser.add_argument("--pretrain-seed", type=int, default=0)
    parser.add_argument(
        "--carracing", type=int, default=None, metavar="STEPS", help="also car racing, this many steps per seed (evaluated every STEPS/10)"
    )
    parser.add_argument("--workers", type=int, default=2, help="simulate's processes (each at nice 19)")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default: $TMPDIR/studio-benchmarks/warm_start; with --record benchmarks/results/warm_start)",
    )
    parser.add_argument("--dry-run", action="store_true", help="print the commands; run nothing")
    parser.add_argument("--record", action="store_true", help="append one row per task to benchmarks/results/records.md")
    args = parser.parse_args()
    for flag, value in (
        ("--seeds", args.seeds),
        ("--steps", args.steps),
        ("--eval-every", args.eval_every),
        ("--pretrain-steps", args.pretrain_steps),
        ("--workers", args.workers),
    ):
        if value < 1:
            parser.error(f"{flag} must be >= 1, got {value}")
    out = args.out or (RESULTS / "warm_start" if args.record else Path(tempfile.gettempdir()) / "studio-benchmarks" / "warm_start")
    tasks = {"pendulum": args.steps, **({"carracing": args.carracing} if args.carracing else {})}
    plans = {task: plan(task, steps, args, out) for task, steps in tasks.items()}
    if args.dry_run:
        for task, commands in plans.items():
            for name, arguments, _ in commands:
                print(f"{task} {name}: nice -n 19 studio {shlex.join(arguments)}")
        return

    benchmark = "python benchmarks/diagnostics/warm_start.py " + shlex.join(sys.argv[1:])
    for task, commands in plans.items():
        run_task(task, commands, out / task)
        cold, warm = figures(out / task / "cold"), figures(out / task / "warm")
        model = pretrained(commands[0][2])
        print(f"{task} cold: {describe(cold)}\n{task} warm: {describe(warm)}\n{task} pretrained: {model}", flush=True)
        if args.record:
            link = _shown(out / task)
            append_row(
                SECTION,
                HEADER,
                [
                    f"{datetime.now(UTC):%Y-%m-%d}",
                    f"`{benchmark}`",
                    machine(),
                    f"{task} D-COACH-Full, {tasks[task]} steps, {args.seeds} seeds",
                    describe(cold),
                    describe(warm),
                    model,
                    f"[cold]({link}/cold/summary.json), [warm]({link}/warm/summary.json)",
                ],
            )


if __name__ == "__main__":
    main()
