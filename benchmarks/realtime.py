"""Real-time figures of `studio serve` with a real browser: control-loop period, key latency,
frames and bytes per second in the browser, world-model iterations while serving, peak memory.

    python benchmarks/realtime.py [--seconds 120] [--memory-seconds 600] [--floor-seconds 30] [--env pendulum] [--no-record]

`studio serve` runs as its own process, exactly as a user starts it; a headless Chromium opens
the page and holds ArrowRight for 0.5 s every 2 s, so D-COACH learns while the world model trains.
The figures come from outside the server: the period from the recorded steps' wall times, the
latency from the recorded events (browser event timestamp -> start of the control step that
applied the correction; same clock, same machine), frames and bytes from the page, world-model
iterations from /api/status, peak memory from the server's VmHWM. The first --seconds give the
period, latency and stream figures; the session goes on to --memory-seconds for the peak memory.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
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


def status(api_port: int) -> dict:
    return json.loads(urllib.request.urlopen(f"http://127.0.0.1:{api_port}/api/status", timeout=10).read())


def peak_memory_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def bare_loop_periods(seconds: float, hz: float = 20.0) -> np.ndarray:
    """The machine's own floor: a loop that does nothing but keep a 20 Hz clock, with nothing else running.

    On a shared VM a plain ``time.sleep`` can overshoot by tens of milliseconds; the server's period is
    compared with this floor measured in the same run.
    """
    period, periods, last = 1.0 / hz, [], None
    deadline = start = time.monotonic()
    while time.monotonic() - start < seconds:
        deadline += period
        now = time.monotonic()
        if last is not None:
            periods.append(now - last)
        last = now
        delay = deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    return np.array(periods) * 1000.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=120.0, help="the measured teaching session")
    parser.add_argument("--memory-seconds", type=float, default=600.0, help="total session length for the peak memory")
    parser.add_argument("--env", default="pendulum")
    parser.add_argument("--method", default="dcoach")
    parser.add_argument("--floor-seconds", type=float, default=30.0,
                        help="seconds of a bare 20 Hz loop first, the machine's own jitter (0 skips it)")
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()
    floor = bare_loop_periods(args.floor_seconds) if args.floor_seconds > 0 else np.array([])

    from helpers import CHROMIUM, CHROMIUM_FLAGS, free_port
    from playwright.sync_api import sync_playwright

    from studio.sessions.recorder import read_steps

    sessions = Path(tempfile.mkdtemp(prefix="studio-realtime-"))
    port, api_port = free_port(), free_port()
    studio = Path(sys.executable).with_name("studio")
    server = subprocess.Popen([str(studio), "serve", "--env", args.env, "--method", args.method, "--port", str(port),
                               "--api-port", str(api_port), "--sessions", str(sessions)], cwd=ROOT)
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                first = status(api_port)
                break
            except OSError:
                if server.poll() is not None or time.monotonic() > deadline:
                    raise SystemExit("studio serve did not start")
                time.sleep(0.5)
        received_bytes = [0]
        with sync_playwright() as playwright:
            context = playwright.chromium.launch_persistent_context(
                tempfile.mkdtemp(), executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS,
                viewport={"width": 1600, "height": 1000})
            page = context.new_page()
            page.on("websocket", lambda socket: socket.on(
                "framereceived", lambda payload: received_bytes.__setitem__(0, received_bytes[0] + len(payload))))
            page.goto(f"http://127.0.0.1:{port}")
            page.wait_for_function("window.__studio && window.__studio.connected && "
                                   "Object.keys(window.__studio.controls.keys).length > 0", timeout=60_000)
            time.sleep(2.0)
            start = status(api_port)
            frames0, bytes0, t0 = page.evaluate("window.__studio.frames.scene"), received_bytes[0], time.time()
            started = time.monotonic()
            while time.monotonic() - started < args.seconds:
                page.keyboard.down("ArrowRight")
                time.sleep(HOLD_FOR)
                page.keyboard.up("ArrowRight")
                time.sleep(HOLD_EVERY - HOLD_FOR)
            frames = page.evaluate("window.__studio.frames.scene") - frames0
            stream_bytes = received_bytes[0] - bytes0
            elapsed, t1 = time.monotonic() - started, time.time()
            end = status(api_port)
            while time.monotonic() - started < args.memory_seconds:
                time.sleep(1.0)
                page.evaluate("1")  # keep the driver's event queue drained
            peak_mb = peak_memory_mb(server.pid)
            final = status(api_port)
            context.close()
    finally:
        server.send_signal(signal.SIGINT)
        server.wait(timeout=60)
    folder = sessions / first["session"]
    steps = read_steps(folder)
    wall = steps["wall"][(steps["wall"] >= t0) & (steps["wall"] <= t1)]
    periods_ms = np.diff(wall) * 1000.0
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    first_applied = {}
    for event in events:
        if event["type"] == "applied" and event.get("t_client") is not None and t0 <= event["t_step"] <= t1:
            first_applied.setdefault(event["t_client"], event["t_step"] * 1000.0 - event["t_client"])
    latencies = np.array(list(first_applied.values()))
    wm_iterations, step_count = end["wm_iterations"] - start["wm_iterations"], end["step"] - start["step"]

    p50, p99, pmax = percentiles(periods_ms)
    f50, f99, fmax = percentiles(floor)
    l50, l99, lmax = percentiles(latencies)
    text = (f"period p50/p99/max {p50:.1f}/{p99:.1f}/{pmax:.1f} ms (target p99 <= 55; "
            f"a bare 20 Hz sleep loop on this machine just before: {f50:.1f}/{f99:.1f}/{fmax:.1f}); "
            f"key->step latency p50/p99/max {l50:.1f}/{l99:.1f}/{lmax:.1f} ms over {len(latencies)} presses (target p99 <= 50); "
            f"browser {frames / elapsed:.1f} frames/s (target >= 19), {stream_bytes / elapsed / 1024:.0f} KiB/s; "
            f"steps/s {step_count / elapsed:.2f}; world model {wm_iterations / elapsed:.2f} it/s = "
            f"{wm_iterations / max(1, step_count):.3f} per step; peak memory {peak_mb:.0f} MB after "
            f"{args.memory_seconds / 60:.1f} min (target < 1536)"
            + (f"; learner error: {final['error']}" if final.get("error") else ""))
    print(text)
    if not args.no_record:
        command = "python benchmarks/realtime.py " + " ".join(sys.argv[1:])
        append_row("Real time in the browser (`benchmarks/realtime.py`)", ["date", "command", "machine", "figures"],
                   [f"{datetime.now(timezone.utc):%Y-%m-%d}", f"`{command.strip()}`",
                    f"{platform.machine()}, {os.cpu_count()} cores, {args.env}/{args.method}", text])


if __name__ == "__main__":
    main()
