"""Real-time figures of `studio serve` with a real browser: control-loop period, key latency,
frames and bytes per second in the browser, world-model iterations while serving, peak memory.

    python benchmarks/realtime.py [--seconds 120] [--memory-seconds 600] [--floor-seconds 30] [--env pendulum]
                                  [--hold-every 2.0] [--hold-for 0.5] [--extra-load [--competitor-own-session]]
                                  [--server-arg=--flag=value ...]
                                  [--json] [--write-costs FILE] [--no-record]

`studio serve` runs as its own process, exactly as a user starts it; a headless Chromium opens
the page and holds ArrowRight for --hold-for s every --hold-every s, so D-COACH learns while the world
model trains. The figures come from outside the server: the period from the recorded steps' wall times, the
latency from the recorded events (browser event timestamp -> start of the control step that
applied the correction; same clock, same machine), the correction -> published weights latency from the
events' ``weights`` records, frames and bytes from the page, world-model iterations, the learner's time split
and backlog from /api/status (polled every 0.25 s), CPU per server thread and per process from /proc, peak
memory from the server's VmHWM. The first --seconds give the period, latency, stream, learner and CPU
figures; the session goes on to --memory-seconds for the peak memory.

The server's control loop takes SCHED_FIFO where the OS permits (`studio serve --loop-priority`; the JSON's
``loop_priority`` says what it got); --unprivileged runs the whole benchmark without the right to raise
priorities, as on a user's desktop.

--extra-load starts `studio simulate` beside the server for the whole run (a CPU-bound competitor at the
benchmark's own priority, in the server's session unless --competitor-own-session); --server-arg (repeatable, write it as --server-arg=--wm-precision=fp32) is appended
to the `studio serve` command line; --json prints one JSON object on stdout (NaN as null), everything else
goes to stderr. Chromium's CPU is split by process (renderer, gpu-process, browser, ...) as ``chromium:KIND``.
--write-costs FILE works out this machine's learner cost table from the run for `studio simulate
--learner-costs FILE`, with `studio calibrate`'s own code (``studio.runs.calibrate``: the same readings, the
same ``LearnerCosts.measured`` arithmetic, the same file). `studio calibrate` is the way users measure it: it
needs no Playwright or Chromium, as it opens the page's connections itself without drawing the page; this
benchmark's table has a real browser's drawing beside the server (about half a core on 2 cores), the case
where the two differ.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))

from record import append_row, machine  # noqa: E402

HOLD_EVERY, HOLD_FOR = 2.0, 0.5
POLL_EVERY = 0.25  # seconds between /api/status polls in the measured window
CPU_EVERY = 4  # polls between CPU samples (threads and processes that end mid-window keep their last value)
CLK_TCK = os.sysconf("SC_CLK_TCK")
LEARNER_PARTS = ("world_model", "policy", "publish", "idle")
HZ = 20.0  # studio serve's default control rate


def percentiles(values, qs=(50, 99, 100)) -> list[float]:
    return [float(np.percentile(values, q)) for q in qs] if len(values) else [float("nan")] * len(qs)


def status(api_port: int) -> dict:
    return json.loads(urllib.request.urlopen(f"http://127.0.0.1:{api_port}/api/status", timeout=10).read())


def number(value) -> float | None:
    """``value`` as a float when it is a number (not a bool), else None."""
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def dig(mapping, *keys):
    """mapping[k0][k1]... or None where a level is missing."""
    for key in keys:
        if not isinstance(mapping, dict):
            return None
        mapping = mapping.get(key)
    return mapping


def difference(end, start) -> float | None:
    end, start = number(end), number(start)
    return None if end is None or start is None else end - start


def ratio(numerator, denominator) -> float | None:
    return None if numerator is None or not denominator else numerator / denominator


def peak_memory_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


# -- CPU from /proc ----------------------------------------------------------------------------------
def read_stat(path: str) -> tuple[str, list[str]] | None:
    """(command name, fields 3 onwards) of a /proc stat file, or None once the process or thread is gone."""
    try:
        with open(path) as f:
            text = f.read()
    except OSError:
        return None
    close = text.rindex(")")
    return text[text.index("(") + 1 : close], text[close + 2 :].split()


def ticks(fields: list[str]) -> int:
    return int(fields[11]) + int(fields[12])  # utime + stime: fields 14 and 15


def process_table() -> dict[int, tuple[int, str, int, int]]:
    """pid -> (ppid, command name, start time, CPU ticks) of every process now."""
    table = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (stat := read_stat(f"/proc/{entry}/stat")) is not None:
            comm, fields = stat
            table[int(entry)] = (int(fields[1]), comm, int(fields[19]), ticks(fields))
    return table


def descendants(table: dict, root: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for pid, (ppid, *_rest) in table.items():
        children.setdefault(ppid, []).append(pid)
    found, todo = set(), [root]
    while todo:
        for child in children.get(todo.pop(), ()):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def chromium_kind(pid: int) -> str:
    """A Chromium process's part: its --type (renderer, gpu-process, zygote, utility's sub-type) or "browser"."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            arguments = f.read().decode(errors="replace").replace("\0", " ").split()  # Chromium rewrites its title
    except OSError:
        return "gone"
    kind = next((a.split("=", 1)[1] for a in arguments if a.startswith("--type=")), "browser")
    if kind == "utility":
        sub = next((a.split("=", 1)[1] for a in arguments if a.startswith("--utility-sub-type=")), "")
        kind = sub.rsplit(".", 1)[-1] or kind
    return kind


class CpuWindow:
    """CPU ticks over the measured window of the server's threads, the server, the Playwright browser's
    processes, the competitor and this process. Each thread or process counts from its value at the start
    (0 when it began later) to the last value seen: a sample at the end, and every CPU_EVERY polls between."""

    def __init__(self, server_pid: int, competitor_pid: int | None):
        self.server_pid, self.competitor_pid = server_pid, competitor_pid
        self.first: dict[tuple, int] = {}
        self.last: dict[tuple, int] = {}
        self.started = False
        self.t0 = self.t1 = None

    def _see(self, key: tuple, value: int) -> None:
        self.first.setdefault(key, value if not self.started else 0)
        self.last[key] = value

    def sample(self) -> None:
        task = f"/proc/{self.server_pid}/task"
        try:
            tids = os.listdir(task)
        except OSError:
            tids = []
        for tid in tids:
            if (stat := read_stat(f"{task}/{tid}/stat")) is not None:
                self._see(("thread", int(tid), int(stat[1][19])), ticks(stat[1]))
        for key, path in (("server_total", f"/proc/{self.server_pid}/stat"), ("benchmark_self", "/proc/self/stat")):
            if (stat := read_stat(path)) is not None:
                self._see((key,), ticks(stat[1]))
        table = process_table()
        mine = descendants(table, os.getpid())
        apart = {self.server_pid} | descendants(table, self.server_pid)
        if self.competitor_pid is not None:
            competitor = {self.competitor_pid} | descendants(table, self.competitor_pid)
            apart |= competitor
            for pid in competitor & set(table):
                self._see(("competitor_total", pid, table[pid][2]), table[pid][3])
        for pid in mine - apart:
            _ppid, comm, start, value = table[pid]
            # the Playwright driver is node (comm "node-MainThread"); all else it starts is Chromium: the browser,
            # its zygotes, renderers, GPU and utility processes
            if comm.startswith("node"):
                self._see(("playwright_driver_total", pid, start), value)
            else:
                self._see(("chromium_total", pid, start), value)
                self._see((f"chromium:{chromium_kind(pid)}", pid, start), value)

    def begin(self) -> None:
        self.sample()
        self.started, self.t0 = True, time.monotonic()

    def end(self) -> None:
        self.sample()
        self.t1 = time.monotonic()

    def fractions(self, thread_names: dict[int, str]) -> dict[str, float]:
        """Fraction of one core per server thread name ("other" for tids not in ``thread_names``) and per total."""
        seconds = (self.t1 - self.t0) if self.t0 is not None and self.t1 is not None else 0.0
        sums: dict[str, int] = {}
        for key, value in self.last.items():
            name = thread_names.get(key[1], "other") if key[0] == "thread" else key[0]
            sums[name] = sums.get(name, 0) + value - self.first[key]
        out = {
            name: ticks_ / CLK_TCK / seconds if seconds > 0 else None for name, ticks_ in sorted(sums.items(), key=lambda item: -item[1])
        }
        for total in ("server_total", "chromium_total", "benchmark_self"):
            out.setdefault(total, None)
        return out


class StatusPoller(threading.Thread):
    """Polls /api/status every POLL_EVERY s: the learner's backlog, the server's thread names, and a CPU sample
    every CPU_EVERY polls."""

    def __init__(self, api_port: int, cpu: CpuWindow, thread_names: dict[int, str]):
        super().__init__(name="status-poller", daemon=True)
        self.api_port, self.cpu, self.thread_names = api_port, cpu, thread_names
        self.backlog: list[float] = []
        self.polls = self.failures = 0
        self.stopping = threading.Event()

    def run(self) -> None:
        due = time.monotonic()
        while not self.stopping.wait(max(0.0, due - time.monotonic())):
            due += POLL_EVERY
            self.polls += 1
            try:
                note_status(status(self.api_port), self.backlog, self.thread_names)
            except (OSError, ValueError):
                self.failures += 1
            if self.polls % CPU_EVERY == 0:
                self.cpu.sample()

    def stop(self) -> None:
        self.stopping.set()
        self.join(timeout=30)


def note_status(answer: dict, backlog: list[float], thread_names: dict[int, str]) -> None:
    """Keep a status answer's learner backlog and thread names (name -> native id, inverted)."""
    if (value := number(dig(answer, "learner", "backlog_steps"))) is not None:
        backlog.append(value)
    threads = answer.get("threads")
    if isinstance(threads, dict):
        thread_names.update({int(tid): str(name) for name, tid in threads.items() if number(tid) is not None})


def bare_loop_periods(seconds: float, hz: float = HZ) -> np.ndarray:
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


def press_latencies(events: list[dict], t0: float, t1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Per key press in the window (applied events grouped by ``t_client``, the first applied one of each):
    key -> step latency, and correction -> weights latency (the first ``weights`` event whose step is at least the
    press's first applied step, minus ``t_client``); the learner's part of it (from the end of the corrected
    step, ``t_frame``, to those weights); the number of presses that got no weights event."""
    presses: dict[float, dict] = {}
    for event in events:
        if event.get("type") == "applied" and event.get("t_client") is not None:
            presses.setdefault(event["t_client"], event)
    presses = {t: e for t, e in presses.items() if number(e.get("t_step")) is not None and t0 <= e["t_step"] <= t1}
    weights = [
        (e["step"], e["wall"])
        for e in events
        if e.get("type") == "weights" and number(e.get("step")) is not None and number(e.get("wall")) is not None
    ]
    to_step, to_weights, in_learner, unmatched = [], [], [], 0
    for t_client, event in presses.items():
        to_step.append(event["t_step"] * 1000.0 - t_client)
        wall = next((w for s, w in weights if s >= event.get("step", math.inf)), None)
        if wall is None:
            unmatched += 1
        else:
            to_weights.append(wall * 1000.0 - t_client)
            if number(event.get("t_frame")) is not None:
                in_learner.append((wall - event["t_frame"]) * 1000.0)
    return np.array(to_step), np.array(to_weights), np.array(in_learner), unmatched


def press_hops(events: list[dict], sent: list[dict], t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    """Per key press in the window, the first two hops of its way, in ms: in the page (the key event's time to
    the page script sending it, ``at`` of ``window.__studio.sent``) and from there to the API server having
    read it (the recorded ``press`` event's ``t_server``)."""
    left = {m["t"]: m["at"] for m in sent if number(m.get("t")) is not None and number(m.get("at")) is not None}
    in_page, to_server = [], []
    for event in events:
        t = event.get("t_client")
        if event.get("type") != "press" or t not in left or number(event.get("t_server")) is None:
            continue
        if t0 <= event["t_server"] <= t1:
            in_page.append(left[t] - t)
            to_server.append(event["t_server"] * 1000.0 - left[t])
    return np.array(in_page), np.array(to_server)


def timed_costs(start: dict, end: dict) -> tuple[float | None, float | None]:
    """From two /api/status readings, the learner's own timers: wall ms per policy update (features
    excluded) and per recomputed feature row (None where the server does not time them, or none ran);
    ``studio.runs.calibrate.LearnerReading``'s."""
    from studio.runs.calibrate import LearnerReading

    reading = LearnerReading.between(start, end, seconds=1.0, steps=1)
    return reading.update_ms, reading.row_ms


def clean(value):
    """JSON-ready: NaN and infinities become None, numpy scalars plain numbers."""
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def fmt(value, spec: str = ".1f", scale: float = 1.0) -> str:
    value = number(value)
    return "n/a" if value is None or not math.isfinite(value) else format(value * scale, spec)


def start_competitor(folder: Path, own_session: bool) -> subprocess.Popen:
    """`studio simulate` at the benchmark's priority. ``own_session``: in a session of its own, as a program
    started from another terminal is; with Linux's autogroup scheduling each session then gets its share
    of the CPU as a whole, whatever the nice values inside the others (/proc/sys/kernel/sched_autogroup_enabled)."""
    studio = Path(sys.executable).with_name("studio")
    log = open(folder / "simulate.log", "wb")
    try:
        return subprocess.Popen(
            [str(studio), "simulate", "--env", "pendulum", "--steps", "100000", "--seeds", "1", "--out", str(folder / "out")],
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=log,
            start_new_session=own_session,
        )
    finally:
        log.close()


def stop(process: subprocess.Popen | None, sig: int, timeout: float) -> None:
    """End a process this benchmark started, by its PID: ``sig`` first, SIGKILL after ``timeout`` s."""
    if process is None or process.poll() is not None:
        return
    process.send_signal(sig)
    try:
        process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def write_costs(
    path: Path,
    split: dict,
    *,
    wm_per_step,
    updates_per_step,
    rows_per_step,
    update_ms,
    row_ms,
    log,
    command: str | None = None,
    seconds: float | None = None,
    steps: int | None = None,
) -> None:
    """This run's learner cost table, written by `studio calibrate`'s code (``studio.runs.calibrate``:
    ``LearnerCosts.measured`` on the learner's figures, with where it was measured, as JSON)."""
    from studio.runs.calibrate import LearnerReading, costs_record
    from studio.runs.calibrate import write_costs as write_file

    reading = LearnerReading(
        seconds=seconds,
        steps=steps,
        shares=dict(split),
        wm_per_step=wm_per_step,
        updates_per_step=updates_per_step,
        rows_per_step=rows_per_step,
        update_ms=update_ms,
        row_ms=row_ms,
    )
    costs = reading.costs(1000.0 / HZ)
    command = command or "python benchmarks/realtime.py " + " ".join(sys.argv[1:])
    write_file(path, costs_record(costs, reading, command=command, extra={"page": "headless Chromium (Playwright)"}))
    print(f"wrote {path}: " + ", ".join(f"{k} {v:.2f}" for k, v in costs.to_dict().items()), file=log)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=120.0, help="the measured teaching session")
    parser.add_argument("--memory-seconds", type=float, default=600.0, help="total session length for the peak memory")
    parser.add_argument("--env", default="pendulum")
    parser.add_argument("--method", default="dcoach")
    parser.add_argument(
        "--floor-seconds", type=float, default=30.0, help="seconds of a bare 20 Hz loop first, the machine's own jitter (0 skips it)"
    )
    parser.add_argument("--hold-every", type=float, default=HOLD_EVERY, help="seconds from one ArrowRight press to the next")
    parser.add_argument("--hold-for", type=float, default=HOLD_FOR, help="seconds ArrowRight is held each time")
    parser.add_argument(
        "--extra-load",
        action="store_true",
        help="run `studio simulate --env pendulum --steps 100000 --seeds 1` beside the server throughout",
    )
    parser.add_argument(
        "--competitor-own-session",
        action="store_true",
        help="start the --extra-load competitor in a session of its own, as from another terminal "
        "(by default it shares the server's session: the harder case under autogroup scheduling)",
    )
    parser.add_argument(
        "--server-arg",
        action="append",
        default=[],
        metavar="ARG",
        help="appended to the `studio serve` command line (repeatable; write --server-arg=--flag=value)",
    )
    parser.add_argument(
        "--unprivileged",
        action="store_true",
        help="run everything (the server, Chromium, the competitor) without the right to raise a "
        "thread's priority (CAP_SYS_NICE dropped with setpriv), as a user's desktop runs them: "
        "the control loop then cannot take SCHED_FIFO and Chromium cannot raise its threads to nice -8",
    )
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout; everything else on stderr")
    parser.add_argument(
        "--write-costs",
        type=Path,
        default=None,
        metavar="FILE",
        help="work out this machine's learner cost table from the run and write it to FILE, for `studio simulate "
        "--learner-costs FILE`: `studio calibrate`'s code and file, with a real browser beside the server",
    )
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()
    if args.unprivileged and os.environ.get("STUDIO_BENCHMARK_UNPRIVILEGED") != "1":
        setpriv = shutil.which("setpriv")
        if setpriv is None:
            parser.error("--unprivileged needs setpriv (util-linux)")
        os.environ["STUDIO_BENCHMARK_UNPRIVILEGED"] = "1"
        os.execv(setpriv, [setpriv, "--inh-caps=-sys_nice", "--bounding-set=-sys_nice", sys.executable, *sys.argv])
    if args.competitor_own_session and not args.extra_load:
        parser.error("--competitor-own-session places the --extra-load competitor: give --extra-load too")
    if not 0 < args.hold_for <= args.hold_every:
        parser.error("need 0 < --hold-for <= --hold-every")
    if args.write_costs is not None and (args.server_arg or args.extra_load or args.env != "pendulum" or args.method != "dcoach"):
        parser.error(
            "--write-costs measures the default server (pendulum, D-COACH, no --server-arg, no --extra-load), as the built-in table was"
        )
    if args.write_costs is not None:
        from studio.core.errors import StudioError
        from studio.runs.calibrate import check_costs_path

        try:
            check_costs_path(args.write_costs)
        except StudioError as exc:
            parser.error(str(exc).replace("--out", "--write-costs", 1))
    log = sys.stderr if args.json else sys.stdout
    floor = bare_loop_periods(args.floor_seconds) if args.floor_seconds > 0 else np.array([])

    from helpers import CHROMIUM, CHROMIUM_FLAGS, free_port, served_page
    from playwright.sync_api import sync_playwright

    from studio.sessions.recorder import read_steps

    sessions = Path(tempfile.mkdtemp(prefix="studio-realtime-"))
    port, api_port = free_port(), free_port()
    studio = Path(sys.executable).with_name("studio")
    command = [
        str(studio),
        "serve",
        "--env",
        args.env,
        "--method",
        args.method,
        "--port",
        str(port),
        "--api-port",
        str(api_port),
        "--sessions",
        str(sessions),
        *args.server_arg,
    ]
    serve_log = sessions / "serve.log"  # where the server prints its page's address (with its key)
    server = subprocess.Popen(command, cwd=ROOT, stdout=open(serve_log, "w"), stderr=subprocess.STDOUT)
    competitor = competitor_folder = poller = None
    competitor_exit = None
    thread_names: dict[int, str] = {}
    backlog: list[float] = []
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                first = status(api_port)
                break
            except OSError:
                if server.poll() is not None or time.monotonic() > deadline:
                    raise SystemExit(f"studio serve did not start: {' '.join(command)}\n{serve_log.read_text()[-2000:]}") from None
                time.sleep(0.5)
        if args.extra_load:
            competitor_folder = Path(tempfile.mkdtemp(prefix="studio-realtime-load-"))
            competitor = start_competitor(competitor_folder, args.competitor_own_session)
        cpu = CpuWindow(server.pid, competitor.pid if competitor is not None else None)
        received_bytes = [0]
        with sync_playwright() as playwright:
            context = playwright.chromium.launch_persistent_context(
                tempfile.mkdtemp(), executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS, viewport={"width": 1600, "height": 1000}
            )
            page = context.new_page()
            page.on(
                "websocket",
                lambda socket: socket.on("framereceived", lambda payload: received_bytes.__setitem__(0, received_bytes[0] + len(payload))),
            )
            page_url = served_page(serve_log)
            if page_url is None:
                raise SystemExit(f"studio serve printed no page address: {serve_log.read_text()[-2000:]}")
            page.goto(page_url)
            page.wait_for_function(
                "window.__studio && window.__studio.connected && Object.keys(window.__studio.controls.keys).length > 0", timeout=60_000
            )
            time.sleep(2.0)
            if competitor is not None and competitor.poll() is not None:
                tail = (competitor_folder / "simulate.log").read_bytes()[-2000:].decode(errors="replace")
                raise SystemExit(f"the --extra-load competitor ended before the measured window (exit {competitor.returncode}):\n{tail}")
            start = status(api_port)
            learner_t0 = time.monotonic()
            note_status(start, backlog, thread_names)
            cpu.begin()
            poller = StatusPoller(api_port, cpu, thread_names)
            poller.start()
            frames0, bytes0, t0 = page.evaluate("window.__studio.frames.scene"), received_bytes[0], time.time()
            started = time.monotonic()
            while time.monotonic() - started < args.seconds:
                page.keyboard.down("ArrowRight")
                time.sleep(args.hold_for)
                page.keyboard.up("ArrowRight")
                time.sleep(args.hold_every - args.hold_for)
            frames = page.evaluate("window.__studio.frames.scene") - frames0
            sent = page.evaluate("window.__studio.sent.filter((m) => m.type === 'press')")
            stream_bytes = received_bytes[0] - bytes0
            elapsed, t1 = time.monotonic() - started, time.time()
            poller.stop()
            cpu.end()
            end = status(api_port)
            learner_t1 = time.monotonic()
            note_status(end, backlog, thread_names)
            while time.monotonic() - started < args.memory_seconds:
                time.sleep(1.0)
                page.evaluate("1")  # keep the driver's event queue drained
            peak_mb = peak_memory_mb(server.pid)
            final = status(api_port)
            context.close()
    finally:
        if poller is not None and poller.is_alive():
            poller.stop()
        if competitor is not None:
            competitor_exit = competitor.poll()  # None: still running, as it should be
        stop_started = time.monotonic()
        stop(server, signal.SIGTERM, 120)  # with the competitor still running: the worst case for ending
        shutdown_seconds = time.monotonic() - stop_started
        if competitor is not None:
            stop(competitor, signal.SIGTERM, 10)
    if competitor is not None:
        if competitor_exit is not None:
            tail = (competitor_folder / "simulate.log").read_bytes()[-2000:].decode(errors="replace")
            print(f"warning: the --extra-load competitor ended early (exit {competitor_exit}):\n{tail}", file=sys.stderr)
        shutil.rmtree(competitor_folder, ignore_errors=True)
    backlog += poller.backlog

    folder = sessions / first["session"]
    steps = read_steps(folder)
    wall = steps["wall"][(steps["wall"] >= t0) & (steps["wall"] <= t1)]
    periods_ms = np.diff(wall) * 1000.0
    events = []
    for line in (folder / "events.jsonl").read_text().splitlines():
        try:
            events.append(json.loads(line))
        except ValueError:
            pass
    latencies, to_weights, in_learner, unmatched = press_latencies(events, t0, t1)
    in_page, to_server = press_hops(events, sent, t0, t1)
    wm_iterations, step_count = end["wm_iterations"] - start["wm_iterations"], end["step"] - start["step"]
    learner_seconds = learner_t1 - learner_t0
    policy_updates = difference(dig(end, "learner", "policy_updates"), dig(start, "learner", "policy_updates"))
    learner_wm = difference(dig(end, "learner", "wm_iterations"), dig(start, "learner", "wm_iterations"))
    dropped = difference(dig(end, "learner", "dropped_replays"), dig(start, "learner", "dropped_replays"))
    features = difference(dig(end, "learner", "features_computed"), dig(start, "learner", "features_computed"))
    update_ms, row_ms = timed_costs(start, end)
    split = {
        part: ratio(difference(dig(end, "learner", "seconds", part), dig(start, "learner", "seconds", part)), learner_seconds)
        for part in LEARNER_PARTS
    }
    # of each part's wall time, the share the learner thread was on a core (the rest: waiting for a core or the GIL)
    on_core = {
        part: ratio(
            difference(dig(end, "learner", "cpu_seconds", part), dig(start, "learner", "cpu_seconds", part)),
            difference(dig(end, "learner", "seconds", part), dig(start, "learner", "seconds", part)),
        )
        for part in ("world_model", "policy", "publish")
    }
    cpu_fractions = cpu.fractions(thread_names)

    p50, p99, pmax = percentiles(periods_ms)
    f50, f99, fmax = percentiles(floor)
    l50, l99, lmax = percentiles(latencies)
    pg50, pg99, pgmax = percentiles(in_page)
    sv50, sv99, svmax = percentiles(to_server)
    w50, w99, wmax = percentiles(to_weights)
    i50, i99, imax = percentiles(in_learner)
    lag50, lag99, lagmax = percentiles(backlog)
    threads = ", ".join(
        f"{name} {fmt(v, '.2f')}"
        for name, v in cpu_fractions.items()
        if not name.endswith(("_total", "_self")) and not name.startswith("chromium:")
    )
    browser_parts = ", ".join(
        f"{name.split(':', 1)[1]} {fmt(v, '.2f')}"
        for name, v in cpu_fractions.items()
        if name.startswith("chromium:") and (v or 0) >= 0.005
    )
    text = (
        f"control loop {first.get('loop_priority')}{' (unprivileged run)' if args.unprivileged else ''}; "
        f"period p50/p99/max {p50:.1f}/{p99:.1f}/{pmax:.1f} ms (target p99 within 5 of the bare loop's; "
        f"a bare 20 Hz sleep loop on this machine just before: {f50:.1f}/{f99:.1f}/{fmax:.1f}); "
        f"key->step latency p50/p99/max {l50:.1f}/{l99:.1f}/{lmax:.1f} ms over {len(latencies)} presses (target p99 <= 60; "
        f"of it in the page {fmt(pg50)}/{fmt(pg99)}/{fmt(pgmax)}, page -> API server {fmt(sv50)}/{fmt(sv99)}/{fmt(svmax)}); "
        f"correction->weights p50/p99/max {fmt(w50)}/{fmt(w99)}/{fmt(wmax)} ms over {len(to_weights)} presses"
        f" (from the end of the step: {fmt(i50)}/{fmt(i99)}/{fmt(imax)})" + (f" ({unmatched} without weights)" if unmatched else "") + "; "
        f"browser {frames / elapsed:.1f} frames/s (target >= 19), {stream_bytes / elapsed / 1024:.0f} KiB/s; "
        f"steps/s {step_count / elapsed:.2f}; world model {wm_iterations / elapsed:.2f} it/s = "
        f"{wm_iterations / max(1, step_count):.3f} per step; policy updates {fmt(ratio(policy_updates, step_count), '.3f')} per step "
        f"({fmt(update_ms)} ms each, {fmt(ratio(features, step_count), '.2f')} feature rows per step at {fmt(row_ms)} ms); "
        f"learner backlog p99/max {fmt(lag99, '.0f')}/{fmt(lagmax, '.0f')} steps; learner time world model/policy/publish/idle "
        + "/".join(fmt(split[part], ".0f", 100) for part in LEARNER_PARTS)
        + " %, on a core for "
        + "/".join(fmt(on_core[part], ".0f", 100) for part in on_core)
        + " % of the first three; "
        f"CPU (cores) server {fmt(cpu_fractions['server_total'], '.2f')} ({threads}), "
        f"chromium {fmt(cpu_fractions['chromium_total'], '.2f')} ({browser_parts}), benchmark {fmt(cpu_fractions['benchmark_self'], '.2f')}"
        + (f", competitor {fmt(cpu_fractions.get('competitor_total'), '.2f')}" if args.extra_load else "")
        + "; "
        f"peak memory {peak_mb:.0f} MB after {args.memory_seconds / 60:.1f} min (target < 1536)"
        + (f"; learner error: {final['error']}" if final.get("error") else "")
    )
    print(text, file=log)
    if args.json:
        result = {
            "period_p50_ms": p50,
            "period_p99_ms": p99,
            "period_max_ms": pmax,
            "floor_p50_ms": f50,
            "floor_p99_ms": f99,
            "floor_max_ms": fmax,
            "key_to_step_p50_ms": l50,
            "key_to_step_p99_ms": l99,
            "key_to_step_max_ms": lmax,
            "presses": len(latencies),
            "key_in_page_p50_ms": pg50,
            "key_in_page_p99_ms": pg99,
            "key_in_page_max_ms": pgmax,
            "page_to_server_p50_ms": sv50,
            "page_to_server_p99_ms": sv99,
            "page_to_server_max_ms": svmax,
            "correction_to_weights_p50_ms": w50,
            "correction_to_weights_p99_ms": w99,
            "correction_to_weights_max_ms": wmax,
            "step_to_weights_p50_ms": i50,
            "step_to_weights_p99_ms": i99,
            "step_to_weights_max_ms": imax,
            "presses_without_weights": unmatched,
            "frames_per_second": frames / elapsed,
            "stream_kib_per_second": stream_bytes / elapsed / 1024,
            "steps_per_second": step_count / elapsed,
            "wm_updates_per_step": wm_iterations / max(1, step_count),
            "learner_wm_updates_per_step": ratio(learner_wm, step_count),
            "policy_updates_per_step": ratio(policy_updates, step_count),
            "dropped_replays": dropped,
            "features_computed_per_step": ratio(features, step_count),
            "policy_update_ms": update_ms,
            "feature_row_ms": row_ms,
            "learner_lag_steps_p50": lag50,
            "learner_lag_steps_p99": lag99,
            "learner_lag_steps_max": lagmax,
            "status_polls": poller.polls,
            "status_poll_failures": poller.failures,
            "learner_seconds": split,
            "learner_on_core": on_core,
            "cpu": cpu_fractions,
            "peak_memory_mb": peak_mb,
            "memory_seconds": args.memory_seconds,
            "shutdown_seconds": shutdown_seconds,
            "server_exit_code": server.returncode,
            "steps_recorded_in_order": bool(len(steps["step"]) and np.all(np.diff(steps["step"]) == 1) and steps["step"][0] == 1),
            "steps": step_count,
            "seconds": elapsed,
            "env": args.env,
            "method": args.method,
            "hold_every": args.hold_every,
            "hold_for": args.hold_for,
            "extra_load": args.extra_load,
            "competitor_own_session": args.competitor_own_session if args.extra_load else None,
            "extra_load_ended_early": competitor_exit is not None if args.extra_load else None,
            "server_args": args.server_arg,
            "error": final.get("error"),
            "loop_priority": first.get("loop_priority"),
            "unprivileged": args.unprivileged,
        }
        print(json.dumps(clean(result), allow_nan=False))
    if args.write_costs is not None:
        write_costs(
            args.write_costs,
            split,
            wm_per_step=ratio(learner_wm, step_count),
            updates_per_step=ratio(policy_updates, step_count),
            rows_per_step=ratio(features, step_count),
            update_ms=update_ms,
            row_ms=row_ms,
            log=log,
            seconds=learner_seconds,
            steps=step_count,
        )
    if not args.no_record:
        command = "python benchmarks/realtime.py " + " ".join(sys.argv[1:])
        append_row(
            "Real time in the browser (`benchmarks/realtime.py`)",
            ["date", "command", "machine", "figures"],
            [f"{datetime.now(UTC):%Y-%m-%d}", f"`{command.strip()}`", f"{machine()}, {args.env}/{args.method}", text],
        )


if __name__ == "__main__":
    main()
