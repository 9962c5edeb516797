"""Where a sweep's runs are computed: ``local`` (spawned processes here) or ``ray`` (one task per run
on a cluster). Both return each run's results to the driver, which writes them (``studio.sweep.store``)."""

from __future__ import annotations

import signal
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from typing import Any

from studio.core.config import SimulateConfig
from studio.core.errors import StudioError
from studio.sweep.spec import PlannedRun

BACKENDS = ("local", "ray")


def run_one(config: SimulateConfig) -> tuple[dict, list[dict]]:
    """One run, as `studio simulate` with this one seed computes it (its summary and results).

    What a worker executes; the driver writes the outputs (``write_run``).
    """
    import torch

    from studio.runs.simulate import run_seed, summarize
    from studio.runtime.evaluation import reference_returns

    torch.set_num_threads(1)
    started = time.perf_counter()
    references = reference_returns(config)
    results = [run_seed(config, config.seeds[0])]
    return summarize(config, references, results, time.perf_counter() - started), results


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


def init_local_worker() -> None:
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
        return concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=init_local_worker)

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


def run_ray(runs: list[PlannedRun], address: str | None, num_cpus: int | None, deliver: Deliver, fail: Fail, stop: StopRequest) -> None:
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
            raise StudioError(
                f"cannot {'join the Ray cluster at ' + address if address else 'start a local Ray'}: {exc} "
                "(a cluster started by `ray start` wants its auth token: RAY_AUTH_MODE=token, the token "
                "in ~/.ray/auth_token or RAY_AUTH_TOKEN)"
            ) from None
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


def check_backend(backend: str, workers: int | None, address: str | None) -> None:
    if backend not in BACKENDS:
        raise StudioError(f"unknown --backend {backend!r}: choose one of {', '.join(BACKENDS)}")
    if workers is not None and workers < 1:
        raise StudioError(f"--workers must be >= 1, got {workers}")
    if backend == "local" and address:
        raise StudioError("--address is for --backend ray")
    if backend == "ray" and address and workers is not None:
        raise StudioError(
            "--workers sets the CPUs of the local Ray a sweep starts; with --address the cluster's CPUs decide: drop --workers"
        )
