"""Thread priorities: the learner and the recorder yield the CPU to the 20 Hz control loop."""

from __future__ import annotations

import os
import threading


def lower_thread_priority(nice: int) -> None:
    """Raise the calling thread's nice value (Linux: per thread); a no-op where that is not possible."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except (AttributeError, OSError):
        pass
