"""Real-time figures of `studio serve` with a real browser: control-loop period, key latency,
frames and bytes per second in the browser, world-model iterations while serving, peak memory.

    python benchmarks/realtime.py [--seconds 120] [--memory-seconds 600] [--env pendulum] [--no-record]

One process serves (viser + API + control loop + learner + recorder, exactly `studio serve`), a
headless Chromium opens the page and holds ArrowRight for 0.5 s every 2 s, so D-COACH learns
while the world model trains. Latency is measured from the browser's event timestamp to the
start of the control step that applied the correction (same clock: both on this machine).
The first --seconds give the period, latency and stream figures; the session then goes on to
--memory-seconds in total for the peak memory (ru_maxrss of the serving process).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))

from record import append_row  # noqa: E402

HOLD_EVERY, HOLD_FOR = 2.0, 0.5


def percentiles(values, qs=(50, 99, 100)) -> list[float]:
    return [float(np.percentile(values, q)) for q in qs] if len(values) else [float("nan")] * len(qs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=120.0, help="the measured teaching session")
    parser.add_argument("--memory-seconds", type=float, default=600.0, help="total session length for the peak memory")
    parser.add_argument("--env", default="pendulum")
    parser.add_argument("--method", default="dcoach")
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()

    from helpers import CHROMIUM, CHROMIUM_FLAGS, free_port
    from playwright.sync_api import sync_playwright

    from studio.config import serve_config
    from studio.serve import StudioServer

    sessions = tempfile.mkdtemp(prefix="studio-realtime-")
    server = StudioServer(serve_config(env=args.env, method=args.method, sessions_dir=sessions),
                          port=free_port(), api_port=free_port()).start()
    session = server.session
    received_bytes = [0]
    with sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(tempfile.mkdtemp(), executable_path=CHROMIUM, headless=True,
                                                                args=CHROMIUM_FLAGS, viewport={"width": 1600, "height": 1000})
        page = context.new_page()
        page.on("websocket", lambda socket: socket.on(
            "framereceived", lambda payload: received_bytes.__setitem__(0, received_bytes[0] + len(payload))))
        page.goto(server.url)
        page.wait_for_function("window.__studio && window.__studio.connected && Object.keys(window.__studio.controls.keys).length > 0",
                               timeout=60_000)
        time.sleep(2.0)
        session.periods.clear()
        frames0, bytes0, wm0, step0 = page.evaluate("window.__studio.frames.scene"), received_bytes[0], session.learner.wm_iterations, session.step
        started = time.monotonic()
        next_hold = started + 1.0
        while time.monotonic() - started < args.seconds:
            if time.monotonic() >= next_hold:
                page.keyboard.down("ArrowRight")
                page.wait_for_timeout(HOLD_FOR * 1000)
                page.keyboard.up("ArrowRight")
                next_hold += HOLD_EVERY
            page.wait_for_timeout(50)
        elapsed = time.monotonic() - started
        frames = page.evaluate("window.__studio.frames.scene") - frames0
        stream_bytes = received_bytes[0] - bytes0
        wm_iterations = session.learner.wm_iterations - wm0
        steps = session.step - step0
        periods_ms = np.array(session.periods) * 1000.0
        # latency: each press's first applied step (browser event time -> that step's start)
        first_applied = {}
        for t_client, _, t_step, step in list(session.applied):
            if t_client is not None and t_client not in first_applied:
                first_applied[t_client] = t_step * 1000.0 - t_client
        latencies = np.array(list(first_applied.values()))
        while time.monotonic() - started < args.memory_seconds:
            page.wait_for_timeout(1000)
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        error = session.error
        context.close()
    server.stop()

    p50, p99, pmax = percentiles(periods_ms)
    l50, l99, lmax = percentiles(latencies)
    figures = {
        "period_ms": (p50, p99, pmax), "latency_ms": (l50, l99, lmax), "presses": len(latencies),
        "frames_per_s": frames / elapsed, "bytes_per_s": stream_bytes / elapsed,
        "wm_iterations_per_s": wm_iterations / elapsed, "wm_per_step": wm_iterations / max(1, steps),
        "steps_per_s": steps / elapsed, "peak_mb": peak_mb, "learner_error": error,
    }
    text = (f"period p50/p99/max {p50:.1f}/{p99:.1f}/{pmax:.1f} ms (target p99 <= 55); "
            f"key->step latency p50/p99/max {l50:.1f}/{l99:.1f}/{lmax:.1f} ms over {len(latencies)} presses (target p99 <= 50); "
            f"browser {frames / elapsed:.1f} frames/s (target >= 19), {stream_bytes / elapsed / 1024:.0f} KiB/s; "
            f"steps/s {steps / elapsed:.2f}; world model {wm_iterations / elapsed:.2f} it/s = {wm_iterations / max(1, steps):.3f} per step; "
            f"peak memory {peak_mb:.0f} MB after {args.memory_seconds / 60:.0f} min (target < 1536)"
            + (f"; learner error: {error}" if error else ""))
    print(text)
    if not args.no_record:
        command = "python benchmarks/realtime.py " + " ".join(sys.argv[1:])
        append_row("Real time in the browser (`benchmarks/realtime.py`)", ["date", "command", "machine", "figures"],
                   [f"{datetime.now(timezone.utc):%Y-%m-%d}", f"`{command.strip()}`",
                    f"{platform.machine()}, {os.cpu_count()} cores, {args.env}/{args.method}", text])


if __name__ == "__main__":
    main()
