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
import fcntl
import hashlib
import itertools
import json
import os
import re
import shutil
import signal
import socket
import sys
import threading
import time
import tomllib
import traceback
import types
import typing
from collections import deque
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

from studio.config import SimulateConfig, task_defaults
from studio.errors import StudioError

SWEEP_FILE = "sweep.json"
LOCK_FILE = "sweep.lock"
RUNS = "runs"
FAILURES = "failures"
RUN_FILE = "run.json"  # written last into a run folder: its presence means the run finished
PARTIAL = ".partial-"
HASH_CHARS = 12

ALIASES = {"arch": "model.arch"}  # the paper's third axis, short for its config field
RESERVED = {
    "seeds": "seeds are a grid axis: put `seeds = N` (a count) or `seeds = [...]` under [grid]",
    "workers": "each run is one seed in one process: give the sweep's parallelism with --workers",
}
BACKENDS = ("local", "ray")


# -- the spec -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Setting:
    """One key of the spec: where it is in the TOML, which config field it sets, its value(s).

    Args:
        path: its TOML path, e.g. ``grid.teacher.error_prob`` (what error messages name).
        field: the SimulateConfig field path it sets, e.g. ``teacher.error_prob``.
        values: the values, checked and converted to the field's type (one for [base]).
    """

    path: str
    field: str
    values: tuple


@dataclass(frozen=True)
class Spec:
    """A checked sweep spec: [base] settings, the [grid] axes in file order, and the seeds."""

    path: Path
    text: str
    base: tuple[Setting, ...]
    grid: tuple[Setting, ...]
    seeds: tuple[int, ...]

    def base_values(self) -> dict[str, Any]:
        return {s.field: s.values[0] for s in self.base}

    def points(self) -> list[dict[str, Any]]:
        """Every configuration's grid values (field path -> value), the grid's product in file order."""
        fields = [axis.field for axis in self.grid]
        return [dict(zip(fields, combo)) for combo in itertools.product(*(axis.values for axis in self.grid))]


def _hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _nested_fields() -> dict[str, type]:
    """SimulateConfig's fields that are themselves config tables (model, teacher, ...)."""
    return {name: hint for name, hint in _hints(SimulateConfig).items() if dataclasses.is_dataclass(hint)}


def _describe(hint) -> str:
    if typing.get_origin(hint) in (types.UnionType, typing.Union):
        return " or ".join(_describe(arg) for arg in typing.get_args(hint) if arg is not type(None))
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(hint, str(hint))


def _convert(value: Any, hint, path: str) -> Any:
    """``value`` as the field's type (an integer for a float field becomes a float, so that 0 and
    0.0 name the same run); a StudioError naming ``path`` if it is of the wrong type."""
    if typing.get_origin(hint) in (types.UnionType, typing.Union):  # TOML has no null: the value is the other type
        hint = next(arg for arg in typing.get_args(hint) if arg is not type(None))
    ok = {
        bool: isinstance(value, bool),
        int: isinstance(value, int) and not isinstance(value, bool),
        float: isinstance(value, (int, float)) and not isinstance(value, bool),
        str: isinstance(value, str),
    }.get(hint)
    if ok is None:
        raise StudioError(f"{path}: cannot be set from a sweep spec")
    if not ok:
        got = "a table" if isinstance(value, dict) else "a list" if isinstance(value, list) else f"{value!r}"
        raise StudioError(f"{path}: expected {_describe(hint)}, got {got}")
    return float(value) if hint is float else value


def _leaves(table: dict, where: str, cls=SimulateConfig, prefix: str = "") -> list[tuple[str, str, Any, Any]]:
    """(TOML path, config field path, raw value, field type) for every leaf of ``table``, checking
    that every key names a field of ``cls`` (dotted keys and sub-tables go into nested configs)."""
    hints = _hints(cls)
    nested = _nested_fields() if cls is SimulateConfig else {}
    leaves = []
    for key, value in table.items():
        path = f"{where}.{key}"
        if cls is SimulateConfig and key in RESERVED and not (key == "seeds" and where == "grid"):
            raise StudioError(f"{path}: {RESERVED[key]}")
        name = ALIASES.get(key, key) if cls is SimulateConfig else key
        if "." in name:  # an alias into a nested table
            table_name, leaf = name.split(".", 1)
            leaves.append((path, name, value, _hints(nested[table_name])[leaf]))
            continue
        if name not in hints:
            known = ", ".join(sorted(set(hints) - set(RESERVED) | (set(ALIASES) if cls is SimulateConfig else set())))
            raise StudioError(f"{path}: unknown key; {cls.__name__} has {known}")
        if name in nested:
            if not isinstance(value, dict):
                raise StudioError(f"{path}: a table of {nested[name].__name__} settings (e.g. {path}.<field> = ...), got {value!r}")
            leaves += _leaves(value, path, nested[name], prefix=f"{name}.")
        else:
            leaves.append((path, prefix + name, value, hints[name]))
    return leaves


def _check_unique_fields(settings: list[Setting]) -> None:
    seen: dict[str, str] = {}
    for setting in settings:
        if setting.field in seen:
            raise StudioError(f"{setting.path}: sets {setting.field}, as {seen[setting.field]} does; set it in one place")
        seen[setting.field] = setting.path


def _base_settings(table: Any) -> list[Setting]:
    if not isinstance(table, dict):
        raise StudioError(f"base: expected a table ([base]), got {table!r}")
    return [Setting(path, field, (_convert(value, hint, path),)) for path, field, value, hint in _leaves(table, "base")]


def _grid_settings(table: dict) -> list[Setting]:
    settings = []
    for path, field, values, hint in _leaves(table, "grid"):
        if not isinstance(values, list):
            raise StudioError(f"{path}: a grid key takes a list of values (e.g. {path.split('.', 1)[1]} = [{json.dumps(values)}]), got {values!r}")
        if not values:
            raise StudioError(f"{path}: an empty list: give at least one value (or move the key to [base])")
        converted = tuple(_convert(value, hint, f"{path}[{i}]") for i, value in enumerate(values))
        if len(set(map(repr, converted))) < len(converted):
            raise StudioError(f"{path}: a value is listed twice ({list(values)})")
        settings.append(Setting(path, field, converted))
    return settings


def _seeds(value: Any) -> tuple[int, ...]:
    path = "grid.seeds"
    if isinstance(value, bool) or not isinstance(value, (int, list)):
        raise StudioError(f"{path}: a count of seeds (seeds = 20: seeds 0..19) or a list of seeds, got {value!r}")
    if isinstance(value, int):
        if value < 1:
            raise StudioError(f"{path}: the count must be >= 1, got {value}")
        return tuple(range(value))
    if not value:
        raise StudioError(f"{path}: an empty list: give at least one seed")
    for i, seed in enumerate(value):
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise StudioError(f"{path}[{i}]: a seed is an integer >= 0, got {seed!r}")
    if len(set(value)) < len(value):
        raise StudioError(f"{path}: a seed is listed twice ({value})")
    return tuple(value)


def resolve(values: dict[str, Any], seed: int) -> SimulateConfig:
    """The SimulateConfig of one run: the env's task defaults, then ``values`` (field path -> value).

    The same config `studio simulate` builds from the same settings given as flags, for one seed.
    """
    env = values.get("env", SimulateConfig.env)
    defaults = task_defaults(env)
    nested = {}
    for name, cls in _nested_fields().items():
        start = getattr(defaults, name) if hasattr(defaults, name) else cls()
        changes = {field.split(".", 1)[1]: v for field, v in values.items() if field.startswith(name + ".")}
        nested[name] = dataclasses.replace(start, **changes)
    top = {field: v for field, v in values.items() if "." not in field}
    return SimulateConfig(**top, **nested, seeds=(seed,), workers=1)


def _rejection(values: dict[str, Any]) -> str | None:
    try:
        resolve(values, seed=0)
    except StudioError as exc:
        return str(exc)
    return None


def _check_values(spec: Spec) -> None:
    """Every value the config would reject, reported at its TOML path before anything runs."""
    base = spec.base_values()
    if (message := _rejection(base)) is not None:
        culprits = [s.path for s in spec.base if _rejection({s.field: s.values[0]}) is not None]
        raise StudioError(f"{', '.join(culprits or [s.path for s in spec.base])}: rejected: {message}")
    for axis in spec.grid:
        for i, value in enumerate(axis.values):
            if (message := _rejection({**base, axis.field: value})) is not None:
                raise StudioError(f"{axis.path}: {json.dumps(value)} (item {i + 1} of the list) is rejected: {message}")
    for point in spec.points():
        if (message := _rejection({**base, **point})) is not None:
            combination = ", ".join(f"{field} = {json.dumps(value)}" for field, value in point.items())
            raise StudioError(f"grid: the combination {combination} is rejected: {message}")


def parse_spec(text: str, path: Path) -> Spec:
    """A checked Spec from TOML text; a StudioError naming the bad field's TOML path otherwise."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudioError(f"{path}: not valid TOML: {exc}") from None
    try:
        unknown = sorted(set(data) - {"base", "grid"})
        if unknown:
            raise StudioError(f"{unknown[0]}: unknown table; a sweep spec has [base] and [grid]")
        if "grid" not in data:
            raise StudioError("grid: missing; give a [grid] table with at least `seeds = N`")
        grid = data["grid"]
        if not isinstance(grid, dict):
            raise StudioError(f"grid: expected a table ([grid]), got {grid!r}")
        if not grid:
            raise StudioError("grid: empty; give at least `seeds = N`")
        if "seeds" not in grid:
            raise StudioError("grid.seeds: missing; give a count (seeds = 20) or a list (seeds = [0, 3])")
        seeds = _seeds(grid["seeds"])
        base = _base_settings(data.get("base", {}))
        axes = _grid_settings({k: v for k, v in grid.items() if k != "seeds"})
        _check_unique_fields(base + axes)
        spec = Spec(path=path, text=text, base=tuple(base), grid=tuple(axes), seeds=seeds)
        _check_values(spec)
    except StudioError as exc:
        raise StudioError(f"{path}: {exc}") from None
    return spec


def load_spec(path: Path) -> Spec:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise StudioError(f"cannot read the sweep spec {path}: {exc.strerror}") from None
    return parse_spec(text, Path(path))


# -- the runs -----------------------------------------------------------------------------------

def config_hash(values: dict) -> str:
    """A stable hash of a config's dict (``SimulateConfig.to_dict()``)."""
    blob = json.dumps(values, sort_keys=True, separators=(",", ":"), default=list)
    return hashlib.sha256(blob.encode()).hexdigest()[:HASH_CHARS]


@dataclass(frozen=True)
class PlannedRun:
    """One seed of one configuration.

    Args:
        name: its folder under OUT/runs: env, method, arch, seed and the hash of its full config.
        config: the resolved SimulateConfig (one seed, one worker).
        point: its grid values (field path -> value).
        configuration: the hash of its config without the seed: the runs that report averages.
    """

    name: str
    config: SimulateConfig
    point: dict
    configuration: str

    @property
    def seed(self) -> int:
        return self.config.seeds[0]


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "run"


def plan(spec: Spec) -> list[PlannedRun]:
    """Every run of the sweep, seed by seed (all configurations of seed 0 first), so that a sweep
    cut short has a few seeds of every configuration rather than every seed of a few."""
    base = spec.base_values()
    runs = []
    for seed in spec.seeds:
        for point in spec.points():
            config = resolve({**base, **point}, seed)
            values = config.to_dict()
            without_seed = {k: v for k, v in values.items() if k != "seeds"}
            name = _slug(f"{config.env}-{config.method}-{config.model.arch}-s{seed}") + "-" + config_hash(values)
            runs.append(PlannedRun(name=name, config=config, point=point, configuration=config_hash(without_seed)))
    return runs


def check_environments(spec: Spec, runs: list[PlannedRun]) -> None:
    """Make each distinct env once and check its oracle, as `studio simulate` does before running."""
    from studio.envs import make_env
    from studio.teachers import check_oracle, load_oracle

    where = {s.field: s.path for s in spec.base + spec.grid}
    seen = set()
    for run in runs:
        config = run.config
        key = (config.env, config.oracle, config.episode_steps)
        if key in seen:
            continue
        seen.add(key)
        try:
            env = make_env(config.env, episode_steps=config.episode_steps)
            try:
                check_oracle(load_oracle(config.oracle, config.env), env, config.oracle or config.env)
            finally:
                env.close()
        except StudioError as exc:
            path = where.get("oracle") if config.oracle else None
            path = path or where.get("env", "base.env (the default, pendulum)")
            raise StudioError(f"{spec.path}: {path}: {exc}") from None


def is_finished(out: Path, name: str) -> bool:
    return (out / RUNS / name / RUN_FILE).is_file()


def run_one(config: SimulateConfig) -> tuple[dict, list[dict]]:
    """One run, as `studio simulate` with this one seed computes it (its summary and results).

    What a worker executes; the driver writes the outputs (``write_run``).
    """
    import torch

    from studio.runtime.evaluation import reference_returns
    from studio.simulate import run_seed, summarize

    torch.set_num_threads(1)
    started = time.perf_counter()
    references = reference_returns(config)
    results = [run_seed(config, config.seeds[0])]
    return summarize(config, references, results, time.perf_counter() - started), results


def write_run(out: Path, run: PlannedRun, summary: dict, results: list[dict]) -> Path:
    """Write a finished run's outputs into a partial folder, then rename it into place."""
    from studio.simulate import write_outputs

    runs = out / RUNS
    final = runs / run.name
    partial = runs / f"{PARTIAL}{run.name}-{os.getpid()}"
    shutil.rmtree(partial, ignore_errors=True)
    write_outputs(partial, summary, results)
    (partial / RUN_FILE).write_text(json.dumps({
        "name": run.name, "configuration": run.configuration, "seed": run.seed, "point": run.point,
        "finished": _now(), "host": socket.gethostname(),
    }, indent=2) + "\n")
    if final.exists():  # an unfinished folder from elsewhere: a finished one is never passed here
        shutil.rmtree(final)
    os.rename(partial, final)
    (out / FAILURES / f"{run.name}.txt").unlink(missing_ok=True)
    return final


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _clear_partials(out: Path) -> None:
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
        entry = configurations.setdefault(run.configuration, {"configuration": run.configuration, "point": run.point,
                                                              "env": run.config.env, "method": run.config.method,
                                                              "arch": run.config.model.arch, "runs": []})
        entry["runs"].append({"name": run.name, "seed": run.seed})
    data = {
        "spec": str(spec.path), "spec_text": spec.text, "written": _now(),
        "grid": {axis.field: list(axis.values) for axis in spec.grid}, "base": spec.base_values(),
        "seeds": list(spec.seeds), "configurations": list(configurations.values()),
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

    def acquire(self) -> "SweepLock":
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
                    f"{holder.get('pid', 'its pid')}) and run this again") from None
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
        os.pwrite(fd, (json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": _now(),
                                   "command": " ".join(sys.argv)}) + "\n").encode(), 0)
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is None:
            return
        self.path.unlink(missing_ok=True)  # while still holding the flock: nobody takes a lock we delete
        os.close(self.fd)
        self.fd = None

    def __enter__(self) -> "SweepLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _read_holder(fd: int) -> dict:
    try:
        data = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
        return data if isinstance(data, dict) else {}
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}


# -- running ------------------------------------------------------------------------------------

Deliver = Callable[[PlannedRun, tuple], None]
Fail = Callable[[PlannedRun, str], None]
POLL_SECONDS = 0.5  # how often a waiting driver looks whether it was asked to stop


class StopRequest:
    """Ctrl-C and SIGTERM, taken between runs rather than wherever they land.

    A signal only sets a flag; the driver's loop calls ``check()`` between waits and stops there,
    so a stop never cuts into the writing of a finished run (or an import under way, which would
    turn the KeyboardInterrupt into an ImportError). A second signal raises at once.
    """

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}

    def __call__(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def install(self) -> None:
        """Take SIGINT and SIGTERM (again: ray.init puts its own SIGTERM handler in); main thread only."""
        if threading.current_thread() is not threading.main_thread():
            return
        for signum in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(signum) is signal.SIG_IGN:
                continue  # ignored on purpose (a background job's SIGINT): leave it so
            previous = signal.signal(signum, self)
            self._previous.setdefault(signum, previous)

    def restore(self) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous.clear()

    def check(self) -> None:
        if self.requested:
            raise KeyboardInterrupt


def _init_local_worker() -> None:
    import torch

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's: it stops the workers itself
    torch.set_num_threads(1)


def run_local(runs: list[PlannedRun], workers: int, deliver: Deliver, fail: Fail, stop: StopRequest) -> None:
    """``workers`` spawned processes, at most one run each at a time (so a run in flight is a
    run being computed: a worker that dies fails exactly those, and the pool is started again)."""
    import concurrent.futures
    import multiprocessing
    from concurrent.futures.process import BrokenProcessPool

    context = multiprocessing.get_context("spawn")

    def new_pool():
        return concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_local_worker)

    queue, in_flight = deque(runs), {}
    pool = new_pool()
    try:
        while queue or in_flight:
            stop.check()
            while queue and len(in_flight) < workers:
                run = queue.popleft()
                in_flight[pool.submit(run_one, run.config)] = run
            done, _ = concurrent.futures.wait(in_flight, timeout=POLL_SECONDS, return_when=concurrent.futures.FIRST_COMPLETED)
            broken = False
            for future in done:
                run = in_flight.pop(future)
                try:
                    result = future.result()
                except BrokenProcessPool:
                    broken = True
                    fail(run, "its worker process died (killed, or out of memory) while it ran")
                except Exception:
                    fail(run, traceback.format_exc())
                else:
                    deliver(run, result)
            if broken:  # the pool is unusable and took every run in flight with it
                for run in in_flight.values():
                    fail(run, "lost when another run's worker process died")
                in_flight.clear()
                _stop_pool(pool)
                pool = new_pool()
    finally:
        _stop_pool(pool)


def _stop_pool(pool) -> None:
    """Shut the pool down without waiting for the runs in flight (their workers are terminated)."""
    processes = list(getattr(pool, "_processes", {}).values())  # no public way before Python 3.14
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5)


def run_ray(runs: list[PlannedRun], address: str | None, num_cpus: int | None, deliver: Deliver, fail: Fail,
            stop: StopRequest) -> None:
    """One Ray task per run (one CPU, one torch thread), results returned to the driver.

    Connects to the cluster at ``address``, or starts a local Ray with ``num_cpus`` CPUs (all of
    them if None) unless this process already initialised one. A lost worker's task is retried
    once by Ray; a run that raises is reported and the others go on.
    """
    try:
        import ray
    except ImportError:
        raise StudioError("--backend ray needs ray: pip install -e '.[ray]'") from None

    started_here = not ray.is_initialized()
    if started_here:
        try:
            if address:
                ray.init(address=address)
            else:
                ray.init(address="local", num_cpus=num_cpus, include_dashboard=False)  # a new one, whatever runs here
        except (ConnectionError, RuntimeError, ray.exceptions.RayError) as exc:
            raise StudioError(f"cannot {'join the Ray cluster at ' + address if address else 'start a local Ray'}: {exc} "
                              "(a cluster started by `ray start` wants its auth token: RAY_AUTH_MODE=token, the token "
                              "in ~/.ray/auth_token or RAY_AUTH_TOKEN)") from None
        stop.install()  # ray.init's own SIGTERM handler exits at once; ours stops between runs
    task = ray.remote(num_cpus=1, max_retries=1)(run_one)
    refs = {task.remote(run.config): run for run in runs}
    pending = list(refs)
    try:
        while pending:
            stop.check()
            done, pending = ray.wait(pending, num_returns=1, timeout=POLL_SECONDS)
            for ref in done:
                run = refs[ref]
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    fail(run, str(exc))
                else:
                    deliver(run, result)
    finally:
        for ref in pending:  # Ctrl-C or an error in the driver: leave no task running for nobody
            ray.cancel(ref, force=True)
        if started_here:
            ray.shutdown()


@dataclass
class Outcome:
    """What one `studio sweep` command did."""

    total: int
    skipped: int
    finished: list[str] = dataclasses.field(default_factory=list)
    failed: dict[str, str] = dataclasses.field(default_factory=dict)
    wall_seconds: float = 0.0

    def line(self) -> dict:
        return {"runs": self.total, "already_finished": self.skipped, "finished": len(self.finished),
                "failed": len(self.failed), "wall_seconds": round(self.wall_seconds, 3)}


def run_sweep(spec: Spec, out: Path, *, backend: str = "local", workers: int | None = None, address: str | None = None,
              show_progress: bool = True) -> Outcome:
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
            print(f"studio: note: took over a stale {LOCK_FILE} (pid {lock.stale.get('pid', '?')} on "
                  f"{lock.stale.get('host', '?')}, started {lock.stale.get('started', '?')}, is no longer running)",
                  file=sys.stderr)
        (out / RUNS).mkdir(exist_ok=True)
        (out / FAILURES).mkdir(exist_ok=True)
        _clear_partials(out)
        write_sweep_file(out, spec, runs)
        todo = [run for run in runs if not is_finished(out, run.name)]
        outcome = Outcome(total=len(runs), skipped=len(runs) - len(todo))
        where = (f"local, {workers or 1} worker(s)" if backend == "local"
                 else f"ray at {address}" if address else f"ray, on a local Ray with {workers or 'all the'} CPUs")
        print(f"studio: sweep {spec.path}: {len(runs)} runs, {outcome.skipped} already finished, {len(todo)} to run ({where}) "
              f"into {out}", file=sys.stderr, flush=True)
        bar = tqdm(total=len(todo), unit="run", desc="sweep", disable=not show_progress or not todo, file=sys.stderr)

        def deliver(run: PlannedRun, result: tuple) -> None:
            summary, results = result
            write_run(out, run, summary, results)
            outcome.finished.append(run.name)
            bar.update(1)

        def fail(run: PlannedRun, message: str) -> None:
            (out / FAILURES / f"{run.name}.txt").write_text(f"{_now()}\n{message}\n")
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
            print(f"studio: sweep stopped: {done} of {len(runs)} runs finished in {out}; "
                  "run the same command again to continue", file=sys.stderr)
            raise
        finally:
            stop.restore()
        bar.close()
    outcome.wall_seconds = time.perf_counter() - started
    return outcome


def check_backend(backend: str, workers: int | None, address: str | None) -> None:
    if backend not in BACKENDS:
        raise StudioError(f"unknown --backend {backend!r}: choose one of {', '.join(BACKENDS)}")
    if workers is not None and workers < 1:
        raise StudioError(f"--workers must be >= 1, got {workers}")
    if backend == "local" and address:
        raise StudioError("--address is for --backend ray")
    if backend == "ray" and address and workers is not None:
        raise StudioError("--workers sets the CPUs of the local Ray a sweep starts; with --address the cluster's CPUs decide: drop --workers")


def describe_plan(out: Path, runs: list[PlannedRun]) -> str:
    """One line per run: its folder name, whether it has finished, and its grid point."""
    lines = []
    for run in runs:
        state = "finished" if is_finished(out, run.name) else "to run"
        point = ", ".join(f"{k}={v}" for k, v in run.point.items())
        lines.append(f"{run.name}  {state}  seed {run.seed}{'  ' + point if point else ''}")
    return "\n".join(lines)
