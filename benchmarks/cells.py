"""Run a benchmark's grid of `studio simulate` cells: at most ``workers`` processes at a time, each
at nice 19 and logging to its own OUT/<cell>/run.log; a cell already done is not run again.

Only benchmarks/conveyor.py uses it: its cells differ in the curriculum (``--stages``,
``--stage-world-model``), which a `studio sweep` spec cannot set. Grids of scalar settings are
sweeps (benchmarks/compare.py, benchmarks/robustness.py)."""

from __future__ import annotations

import os
import shlex
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from learning import studio_command

ROOT = Path(__file__).resolve().parents[1]


def _niced() -> None:
    os.nice(19)


def run_cells(cells: Sequence, *, folder: Callable[[object], Path], done: Callable[[object, Path], bool], workers: int) -> list[str]:
    """Run the cells that ``done`` says are not finished in their ``folder``; returns the failed ones'
    names (their folders relative to the grid's root). Each cell has ``simulate_args(out)``."""
    todo = [cell for cell in cells if not done(cell, folder(cell))]
    print(f"{len(cells) - len(todo)} of {len(cells)} cells already done; running {len(todo)} with {workers} worker(s)", flush=True)
    running: list[tuple[str, Path, subprocess.Popen, float]] = []
    failed = []
    while todo or running:
        while todo and len(running) < workers:
            cell = todo.pop(0)
            out = folder(cell)
            out.mkdir(parents=True, exist_ok=True)
            name = f"{out.parent.name}/{out.name}"
            argv = [*studio_command(), *cell.simulate_args(out)]
            print(f"start {name}: studio {shlex.join(argv[len(studio_command()) :])}", flush=True)
            with open(out / "run.log", "w") as log:
                process = subprocess.Popen(argv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, preexec_fn=_niced)
            running.append((name, out, process, time.perf_counter()))
        time.sleep(1.0)
        for entry in [e for e in running if e[2].poll() is not None]:
            name, out, process, started = entry
            running.remove(entry)
            minutes = (time.perf_counter() - started) / 60
            if process.returncode != 0:
                failed.append(name)
                tail = (out / "run.log").read_text()[-2000:]
                print(f"FAILED {name} ({process.returncode}) after {minutes:.1f} min:\n{tail}", flush=True)
            else:
                print(f"done  {name} in {minutes:.1f} min", flush=True)
    return failed
