"""A sweep's folder: the runs' folders (written whole or not at all), sweep.json, failures, and the
lock that keeps one sweep at a time on a folder. ``studio.sweep``'s docstring describes the layout."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import socket
import sys
from datetime import UTC, datetime
from pathlib import Path

from studio.core.errors import StudioError
from studio.sweep.spec import PlannedRun, Spec

SWEEP_FILE = "sweep.json"
LOCK_FILE = "sweep.lock"
RUNS = "runs"
FAILURES = "failures"
RUN_FILE = "run.json"  # written last into a run folder: its presence means the run finished
PARTIAL = ".partial-"


def is_finished(out: Path, name: str) -> bool:
    return (out / RUNS / name / RUN_FILE).is_file()


def write_run(out: Path, run: PlannedRun, summary: dict, results: list[dict]) -> Path:
    """Write a finished run's outputs into a partial folder, then rename it into place."""
    from studio.runs.simulate import write_outputs

    runs = out / RUNS
    final = runs / run.name
    partial = runs / f"{PARTIAL}{run.name}-{os.getpid()}"
    shutil.rmtree(partial, ignore_errors=True)
    write_outputs(partial, summary, results)
    (partial / RUN_FILE).write_text(
        json.dumps(
            {
                "name": run.name,
                "configuration": run.configuration,
                "seed": run.seed,
                "point": run.point,
                "finished": now(),
                "host": socket.gethostname(),
            },
            indent=2,
        )
        + "\n"
    )
    if final.exists():  # an unfinished folder from elsewhere: a finished one is never passed here
        shutil.rmtree(final)
    os.rename(partial, final)
    (out / FAILURES / f"{run.name}.txt").unlink(missing_ok=True)
    return final


def now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def clear_partials(out: Path) -> None:
    """Folders of runs cut off while being written (the sweep holds the lock: none is in use)."""
    for partial in (out / RUNS).glob(PARTIAL + "*"):
        shutil.rmtree(partial, ignore_errors=True)
    for folder in (out / RUNS).iterdir():
        if folder.is_dir() and not (folder / RUN_FILE).exists():
            shutil.rmtree(folder, ignore_errors=True)


def write_sweep_file(out: Path, spec: Spec, runs: list[PlannedRun]) -> None:
    """OUT/sweep.json: the spec and every run (what `studio report` reads), written atomically."""
    configurations: dict[str, dict] = {}
    for run in runs:
        entry = configurations.setdefault(
            run.configuration,
            {
                "configuration": run.configuration,
                "point": run.point,
                "env": run.config.env,
                "method": run.config.method,
                "arch": run.config.model.arch,
                "runs": [],
            },
        )
        entry["runs"].append({"name": run.name, "seed": run.seed})
    data = {
        "spec": str(spec.path),
        "spec_text": spec.text,
        "written": now(),
        "grid": {axis.field: list(axis.values) for axis in spec.grid},
        "base": spec.base_values(),
        "seeds": list(spec.seeds),
        "configurations": list(configurations.values()),
    }
    tmp = out / f".{SWEEP_FILE}.{os.getpid()}"
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, out / SWEEP_FILE)


# -- one sweep per folder -----------------------------------------------------------------------


class SweepLock:
    """OUT/sweep.lock: an exclusive flock held for the sweep's lifetime, the file naming its holder.

    A second sweep over the folder finds the flock taken and refuses, naming the holder's pid. A
    sweep killed outright leaves the file behind, but the kernel drops its flock with the process,
    so the next sweep finds the lock stale and takes it over (``stale`` says whose it was).
    """

    def __init__(self, out: Path) -> None:
        self.path = out / LOCK_FILE
        self.fd: int | None = None
        self.stale: dict | None = None

    def acquire(self) -> SweepLock:
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read_holder(fd)
                os.close(fd)
                raise StudioError(
                    f"another sweep is running over {self.path.parent} (pid {holder.get('pid', '?')} on "
                    f"{holder.get('host', '?')}, since {holder.get('started', '?')}): two sweeps over one folder "
                    f"would run the same runs twice; wait for it to finish, or stop it (Ctrl-C, or kill "
                    f"{holder.get('pid', 'its pid')}) and run this again"
                ) from None
            try:  # the holder may have unlinked the file between our open and our flock
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        previous = _read_holder(fd)
        self.stale = previous or None
        os.ftruncate(fd, 0)
        os.pwrite(
            fd,
            (
                json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": now(), "command": " ".join(sys.argv)}) + "\n"
            ).encode(),
            0,
        )
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is None:
            return
        self.path.unlink(missing_ok=True)  # while still holding the flock: nobody takes a lock we delete
        os.close(self.fd)
        self.fd = None

    def __enter__(self) -> SweepLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _read_holder(fd: int) -> dict:
    try:
        data = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
        return data if isinstance(data, dict) else {}
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}


def describe_plan(out: Path, runs: list[PlannedRun]) -> str:
    """One line per run: its folder name, whether it has finished, and its grid point."""
    lines = []
    for run in runs:
        state = "finished" if is_finished(out, run.name) else "to run"
        point = ", ".join(f"{k}={v}" for k, v in run.point.items())
        lines.append(f"{run.name}  {state}  seed {run.seed}{'  ' + point if point else ''}")
    return "\n".join(lines)
