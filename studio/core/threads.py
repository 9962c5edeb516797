"""Thread priorities: the learner and the recorder yield the CPU to the 20 Hz control loop, and the
loop takes a real-time priority where the OS lets it."""

from __future__ import annotations

import os
import threading


def learner_torch_threads() -> int:
    """Torch threads for the learner: every core but the two that the control loop, the UI and the
    browser need (one on a 2-core machine, where a second torch thread doubled the loop's jitter)."""
    return max(1, (os.cpu_count() or 1) - 2)


def lower_thread_priority(nice: int) -> None:
    """Raise the calling thread's nice value (Linux: per thread); a no-op where that is not possible."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except (AttributeError, OSError):
        pass


LOOP_RT_PRIORITY = 10  # SCHED_FIFO priority of the control loop: above every normal thread, below the kernel's own


def realtime_thread_priority(priority: int = LOOP_RT_PRIORITY) -> str:
    """Put the calling thread under SCHED_FIFO (Linux), so that it gets a core the moment its sleep
    ends; returns "realtime", or "normal" where the OS refuses (a user without CAP_SYS_NICE or an
    rtprio limit) or has no such policy.

    Why: on two cores the learner and the browser keep both busy, and a woken normal thread waited
    for a core: p99 16 ms past its deadline, most of the loop's jitter (a browser run as root also
    raises its own threads to nice -8). Under SCHED_FIFO the wake-up is late by 0.05 ms
    (docs/history/real-time.md). The loop sleeps most of each period, so it cannot starve the rest;
    the kernel's real-time throttling bounds it in any case.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # 0: this thread
        return "realtime"
    except (AttributeError, OSError):
        return "normal"


M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc mallopt parameters
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024  # glibc's upper limit for this parameter on 64-bit


def keep_freed_memory() -> bool:
    """Let glibc keep freed blocks of up to 32 MiB for reuse instead of unmapping them.

    A training pass allocates and frees tens of activation tensors of a few MB each; by default
    glibc returns every block over 128 KiB to the kernel when it is freed, and the next pass
    faults its pages in again and zeroes them: about a sixth of a world-model iteration here
    (benchmarks/wm_throughput.py). Returns whether the setting took (glibc only).
    """
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        return bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(libc.mallopt(M_TRIM_THRESHOLD, 4 * MMAP_THRESHOLD_BYTES))
    except (OSError, AttributeError):
        return False
