"""A diagnostic, not a feature: where the control loop's late steps come from.

    python benchmarks/diagnostics/loop_wakeup.py [--seconds 40] [--server-arg=--loop-priority=normal] [--unprivileged]

benchmarks/diagnostics/loop_wakeup.py compiles wake.c and puts this folder first on the server's PYTHONPATH,
so that Python loads this module at start-up. It replaces ``TeachingSession._loop`` with a copy
whose sleep is ``sleep_until`` from wake.c. That C function reads the clock the moment the thread
wakes, before Python takes the GIL back. Each step then splits its lateness into:
- the OS's part: a core for the woken thread;
- the GIL's part: the wait for the interpreter lock once the thread runs.

At exit it writes one row per step to $LOOP_WAKEUP_OUT: (start, tick seconds, OS late, GIL wait,
step). The copy keeps the loop's logic (the priority, the tick, the fresh schedule after a stall).
"""

import atexit
import ctypes
import importlib.abc
import importlib.util
import json
import os
import sys
import time

ROWS: list = []


def _instrument() -> None:
    from studio.core.threads import realtime_thread_priority
    from studio.runtime import session as module

    library = ctypes.CDLL(os.environ["LOOP_WAKEUP_LIB"])
    library.sleep_until.restype = ctypes.c_double
    library.sleep_until.argtypes = [ctypes.c_double]

    def _loop(self) -> None:
        if self.config.loop_priority == "realtime":
            self.loop_priority = realtime_thread_priority()
        period = 1.0 / self.config.hz
        deadline = time.monotonic()
        while not self._stop.is_set():
            deadline += period
            started = time.monotonic()
            if self._running.is_set():
                try:
                    self._tick()
                except Exception as exc:
                    self.learner.error = f"control loop stopped: {type(exc).__name__}: {exc}"
                    self._running.clear()
            ended = time.monotonic()
            if deadline > ended:
                woke = library.sleep_until(deadline)  # the clock read in C, before the GIL is taken back
                running = time.monotonic()
                ROWS.append((started, ended - started, woke - deadline, running - woke, self.step))
            elif deadline < ended - period:
                deadline = time.monotonic()

    module.TeachingSession._loop = _loop


class _AfterImport(importlib.abc.MetaPathFinder):
    """Instrument studio.runtime.session as soon as it is imported."""

    def find_spec(self, name, path, target=None):
        if name != "studio.runtime.session":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        execute = spec.loader.exec_module

        def exec_module(module):
            execute(module)
            _instrument()

        spec.loader.exec_module = exec_module
        return spec


def _write() -> None:
    if ROWS:  # only the server's loop has rows (the benchmark's own process loads this module too)
        with open(os.environ["LOOP_WAKEUP_OUT"], "w") as f:
            json.dump(ROWS, f)


if os.environ.get("LOOP_WAKEUP_OUT") and os.environ.get("LOOP_WAKEUP_LIB"):
    sys.meta_path.insert(0, _AfterImport())
    atexit.register(_write)
