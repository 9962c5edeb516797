"""Lockstep serving: how fast `studio serve --clock lockstep` + `studio teach` run, and whether
they agree with `studio simulate` on the same settings.

    python benchmarks/lockstep.py [--env pendulum] [--method dcoach] [--steps 2000] [--seed 0]
        [--eval-every 500] [--eval-episodes 3] [--no-record]

Runs, one after the other on an otherwise idle machine: (1) `studio serve --clock lockstep
--allow-scripted-teacher` with `studio teach` as two processes, (2) `studio simulate` with the
same env, method, seed, budget and teacher defaults. Reports the lockstep session's steps per
second (first step to last, evaluations included, as simulate's figure is), simulate's, their
ratio, and the agreement: feedback steps and the final normalised return of both. Appends a row
to benchmarks/results/records.md.
"""

from __future__ import annotations

import argparse
import json
import platform
import socket
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

from record import append_row

SECTION = "Lockstep serving and agreement with simulate (`benchmarks/lockstep.py`)"
HEADER = [
    "date",
    "command",
    "machine",
    "lockstep steps/s",
    "simulate steps/s",
    "ratio",
    "feedback steps (lockstep / simulate)",
    "final normalised (lockstep / simulate)",
    "identical curve",
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _studio(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "studio.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _check(process: subprocess.Popen, what: str) -> str:
    out, err = process.communicate()
    if process.returncode != 0:
        raise SystemExit(f"{what} failed ({process.returncode}):\n{err[-3000:]}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--env", default="pendulum")
    parser.add_argument("--method", default="dcoach", choices=("dcoach", "hg_dagger", "dagger"))
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-every", type=int, default=500)
    parser.add_argument("--eval-episodes", type=int, default=3)
    parser.add_argument("--no-record", action="store_true", help="do not append to benchmarks/results/records.md")
    args = parser.parse_args()
    run = [
        "--env",
        args.env,
        "--method",
        args.method,
        "--steps",
        str(args.steps),
        "--eval-every",
        str(args.eval_every),
        "--eval-episodes",
        str(args.eval_episodes),
    ]

    with tempfile.TemporaryDirectory(prefix="studio-lockstep-") as tmp:
        root = Path(tmp)
        port = _free_port()
        serve = _studio(
            "serve",
            *run,
            "--seed",
            str(args.seed),
            "--clock",
            "lockstep",
            "--allow-scripted-teacher",
            "--api-port",
            str(port),
            "--sessions",
            str(root / "sessions"),
        )
        teach = _studio("teach", "--url", f"http://127.0.0.1:{port}", "--quiet")
        print("lockstep: serve + teach ...", flush=True)
        _check(teach, "studio teach")
        _check(serve, "studio serve")
        (folder,) = (root / "sessions").iterdir()
        events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
        print("simulate ...", flush=True)
        started = time.perf_counter()
        _check(
            _studio("simulate", *run, "--seeds", "1", "--first-seed", str(args.seed), "--out", str(root / "simulate"), "--quiet"),
            "studio simulate",
        )
        simulate_wall = time.perf_counter() - started
        summary = json.loads((root / "simulate" / "summary.json").read_text())

    connect = next(e for e in events if e["type"] == "connect")
    finished = next(e for e in events if e["type"] == "finished")
    evaluations = [e for e in events if e["type"] == "evaluation"]
    lockstep_rate = args.steps / (finished["wall"] - connect["wall"])
    simulate_rate = summary["steps_per_second"]
    identical = [e["return_mean"] for e in evaluations] == [p["return_mean"] for p in summary["curve"]]
    figures = {
        "lockstep steps/s": round(lockstep_rate, 1),
        "simulate steps/s": round(simulate_rate, 1),
        "simulate wall s": round(simulate_wall, 1),
        "feedback": [finished["feedback_steps"], summary["feedback_steps_mean"]],
        "final normalised": [round(evaluations[-1]["normalized"], 4), round(summary["final_normalized_mean"], 4)],
        "identical curve": identical,
    }
    print(json.dumps(figures))
    if not args.no_record:
        command = "python benchmarks/lockstep.py " + " ".join(sys.argv[1:])
        append_row(
            SECTION,
            HEADER,
            [
                datetime.now(UTC).strftime("%Y-%m-%d"),
                f"`{command.strip()}`",
                f"{platform.machine()}, 2 cores",
                f"{lockstep_rate:.1f}",
                f"{simulate_rate:.1f}",
                f"{lockstep_rate / simulate_rate:.2f}",
                f"{finished['feedback_steps']} / {summary['feedback_steps_mean']:.0f}",
                f"{evaluations[-1]['normalized']:.3f} / {summary['final_normalized_mean']:.3f}",
                "yes" if identical else "no",
            ],
        )


if __name__ == "__main__":
    main()
