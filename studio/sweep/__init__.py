"""`studio sweep SPEC`: many `studio simulate` runs, on a local process pool or a Ray cluster, resumable.

A sweep outgrows `studio simulate --seeds` when it crosses methods, architectures and teacher
settings: the paper's grid is 3 tasks x 3 methods x 3 architectures x 20 seeds = 540 runs, days
of one machine. So every run here is one seed of one configuration, run by the same code as
`studio simulate` (``reference_returns``, ``run_seed``, ``summarize``, ``write_outputs``), and
the sweep is a folder of such runs that any number of interruptions leave in a state the same
command continues.

SPEC is a TOML file::

    [base]                      # simulate's options, by their SimulateConfig field names
    steps = 7000
    eval_every = 500
    world_model.updates_per_step = 0.5

    [grid]                      # every key a list of values; the sweep crosses them all
    env = ["pendulum"]
    method = ["dcoach", "hg_dagger"]
    arch = ["full", "mless"]    # short for model.arch
    teacher.error_prob = [0, 0.2]
    seeds = 20                  # a count (0..19) or a list of seeds

An env with stages (the conveyor) takes its curriculum as ``stages = "orange:6000,pear:3000"`` (as
`studio simulate --stages` writes it), in [base] or as a [grid] list.

Each configuration starts from its env's task defaults (``task_defaults``), as `studio simulate
--env` does, then takes [base], then its grid point. A bad SPEC (unknown key, wrong type, empty
list, a value the config rejects, an unknown env) is a ``StudioError`` naming the TOML path of
the bad field, raised before anything runs.

The sweep folder::

    OUT/sweep.json          the spec as resolved: every run's name, grid point and seed
    OUT/sweep.lock          while a sweep runs: its pid (an flock, so a killed sweep's is stale)
    OUT/runs/NAME/          one run: summary.json, curves.csv, curves.png, predictions.png
                            (studio simulate's outputs for its one seed) and run.json
    OUT/failures/NAME.txt   the last failure of a run that failed, with its traceback

NAME ends in a hash of the run's full resolved configuration (seed included), so a changed
setting is a new run and an unchanged one is found again. Why the runs are resumable:

- the worker computes, the driver writes: a worker returns the run's results and the driver
  writes them into ``runs/.partial-NAME-PID`` and renames that to ``runs/NAME`` once complete,
  so a run folder exists only for a finished run. A finished run is never redone; a run that
  crashed, or was cut off by Ctrl-C, a kill or a lost worker, has no folder and is redone from
  the start. Returning the results rather than writing them where the run ran is also what
  makes the Ray backend portable: on a real cluster the workers do not share the driver's disk.
- one sweep at a time per folder: ``sweep.lock`` holds an exclusive flock for the sweep's
  lifetime and names its pid; a second sweep over the folder refuses with that pid, and a lock
  whose holder died (the kernel drops the flock with the process) is taken over, with a note.

Backends: ``local`` runs ``--workers`` spawned processes (never imports ray); ``ray`` submits one
task per run (``num_cpus=1``, one torch thread) to the cluster at ``--address``, or to a local
Ray it starts. Both hand finished runs to the same writer, so their outputs are identical.
A run that fails is reported and the others go on; the command exits 1 if any failed.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from studio.sweep.backends import BACKENDS, StopRequest, check_backend, init_local_worker, run_local, run_one, run_ray
from studio.sweep.spec import (
    ALIASES,
    HASH_CHARS,
    PlannedRun,
    Setting,
    Spec,
    check_environments,
    config_hash,
    load_spec,
    parse_spec,
    plan,
    resolve,
)
from studio.sweep.store import (
    FAILURES,
    LOCK_FILE,
    PARTIAL,
    RUN_FILE,
    RUNS,
    SWEEP_FILE,
    SweepLock,
    clear_partials,
    describe_plan,
    is_finished,
    now,
    write_run,
    write_sweep_file,
)

_init_local_worker = init_local_worker  # the name a sweep started by an older studio hands its restarted workers

__all__ = [
    "ALIASES",
    "BACKENDS",
    "FAILURES",
    "HASH_CHARS",
    "LOCK_FILE",
    "PARTIAL",
    "RUNS",
    "RUN_FILE",
    "SWEEP_FILE",
    "Outcome",
    "PlannedRun",
    "Setting",
    "Spec",
    "StopRequest",
    "SweepLock",
    "check_backend",
    "check_environments",
    "config_hash",
    "describe_plan",
    "is_finished",
    "load_spec",
    "parse_spec",
    "plan",
    "resolve",
    "run_local",
    "run_one",
    "run_ray",
    "run_sweep",
    "write_run",
    "write_sweep_file",
]


@dataclass
class Outcome:
    """What one `studio sweep` command did."""

    total: int
    skipped: int
    finished: list[str] = dataclasses.field(default_factory=list)
    failed: dict[str, str] = dataclasses.field(default_factory=dict)
    wall_seconds: float = 0.0

    def line(self) -> dict:
        return {
            "runs": self.total,
            "already_finished": self.skipped,
            "finished": len(self.finished),
            "failed": len(self.failed),
            "wall_seconds": round(self.wall_seconds, 3),
        }


def run_sweep(
    spec: Spec, out: Path, *, backend: str = "local", workers: int | None = None, address: str | None = None, show_progress: bool = True
) -> Outcome:
    """Run every unfinished run of ``spec`` into ``out`` (holding its lock); returns what happened.

    Ctrl-C or SIGTERM stops the workers and raises KeyboardInterrupt, the runs finished so far
    kept: the same call continues the sweep.
    """
    from tqdm import tqdm

    started = time.perf_counter()
    runs = plan(spec)
    out.mkdir(parents=True, exist_ok=True)
    with SweepLock(out) as lock:
        if lock.stale:
            print(
                f"studio: note: took over a stale {LOCK_FILE} (pid {lock.stale.get('pid', '?')} on "
                f"{lock.stale.get('host', '?')}, started {lock.stale.get('started', '?')}, is no longer running)",
                file=sys.stderr,
            )
        (out / RUNS).mkdir(exist_ok=True)
        (out / FAILURES).mkdir(exist_ok=True)
        clear_partials(out)
        write_sweep_file(out, spec, runs)
        todo = [run for run in runs if not is_finished(out, run.name)]
        outcome = Outcome(total=len(runs), skipped=len(runs) - len(todo))
        where = (
            f"local, {workers or 1} worker(s)"
            if backend == "local"
            else f"ray at {address}"
            if address
            else f"ray, on a local Ray with {workers or 'all the'} CPUs"
        )
        print(
            f"studio: sweep {spec.path}: {len(runs)} runs, {outcome.skipped} already finished, {len(todo)} to run ({where}) into {out}",
            file=sys.stderr,
            flush=True,
        )
        bar = tqdm(total=len(todo), unit="run", desc="sweep", disable=not show_progress or not todo, file=sys.stderr)

        def deliver(run: PlannedRun, result: tuple) -> None:
            summary, results = result
            write_run(out, run, summary, results)
            outcome.finished.append(run.name)
            bar.update(1)

        def fail(run: PlannedRun, message: str) -> None:
            (out / FAILURES / f"{run.name}.txt").write_text(f"{now()}\n{message}\n")
            outcome.failed[run.name] = message
            last = message.strip().splitlines()[-1] if message.strip() else "unknown error"
            bar.write(f"studio: run {run.name} failed: {last} (details in {out / FAILURES / (run.name + '.txt')})", file=sys.stderr)
            bar.update(1)
            bar.set_postfix(failed=len(outcome.failed))

        stop = StopRequest()
        stop.install()
        try:
            if todo and backend == "local":
                run_local(todo, workers or 1, deliver, fail, stop)
            elif todo:
                run_ray(todo, address, workers, deliver, fail, stop)
        except KeyboardInterrupt:
            bar.close()
            done = outcome.skipped + len(outcome.finished)
            print(
                f"studio: sweep stopped: {done} of {len(runs)} runs finished in {out}; run the same command again to continue",
                file=sys.stderr,
            )
            raise
        finally:
            stop.restore()
        bar.close()
    outcome.wall_seconds = time.perf_counter() - started
    return outcome
