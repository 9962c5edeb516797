"""`studio calibrate`: this machine's learner cost table (``LearnerCosts``), measured on a served session.

`studio simulate` spends a fixed learner budget per step (``studio.learners.schedule.LearnerCosts``:
the learner's time per 50 ms step, a world-model iteration, a policy update, a recomputed feature row,
a step record). The built-in table was measured on one 2-core machine; this measures the same six
costs here, the way that table was made, so that `studio simulate --learner-costs FILE` models what
`studio serve` gives a person on this machine.

The measurement. `studio serve` runs as its own process, exactly as a user starts it (pendulum,
D-COACH, 20 Hz, every setting at its default, a session recorded into a temporary folder that is
removed afterwards). This process opens the page's connections and teaches: ArrowRight is held for
0.5 s in every 2 s over the page's own key socket (``/ws/browser``, the messages studio.js sends),
so D-COACH learns while the world model trains. Once the world model has begun training (its
sequence buffer filled) and 2 s more have passed, the learner's counters are read from
``/api/status``; ``seconds`` later they are read again. Between the two: the learner's wall time by
part (world model, policy, publishing, idle), its world-model iterations, policy updates and
recomputed feature rows per control step, and its own timers of those updates and rows. They go
through ``LearnerCosts.measured``, the arithmetic that made the built-in table
(docs/history/learner-budget.md), and the file holds its six fields plus where and when they were
measured (``measured``, a key ``learner_costs_from`` leaves out). Whatever else runs on the machine
competes with the learner and so enters the costs; ``OtherLoad`` measures how much CPU other programs
took over the window, and the command warns where it was more than a little.

How "the page open" differs from ``benchmarks/realtime.py``. That benchmark opens the page in a
headless Chromium driven by Playwright, a test-only dependency (pyproject.toml's ``test`` extra)
that users of ``pip install studio`` lack, along with a Chromium binary. Here the page's load on the
server is made without a browser: this process is a client of the same three sockets the page
opens, each as the page uses it. ``/ws/frames`` (every packet received and decoded: the scene's
JPEG and the two gray frames, as studio.js draws them), viser's own websocket on the page port (its
status, counters and curves, received as the page receives them) and ``/ws/browser`` (the key's
presses and releases, stamped as the page stamps them). So the server does all it does for an
open page: the UI publisher encodes and sends every frame, viser serializes and sends every update,
the API reads every press, and the control loop turns the held key into a correction each step.
What is not reproduced is the browser's own drawing: Chromium's renderer and compositor, about half
a core on the 2-core machine (docs/design.md, "An env step reaches the browser"), beside the server
rather than in it.

Why it is still the right table. The six costs are the learner thread's own: its share of the
server's wall time and what its updates, rows and iterations took, by its own clocks. The browser
enters them only by competing for a core. Where the machine has a core to spare beside the control
loop, the learner, the API and the browser (4 cores or more), the two measurements should agree. On a
2-core machine the browser's half core is taken from the learner now and then, and a world-model
iteration measured here comes out somewhat cheaper than with a real browser beside it, so the file
is a little generous to simulate there; ``benchmarks/realtime.py --write-costs FILE`` (which calls
this module's arithmetic on its Chromium run) measures that case with the browser included.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import platform
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse
import urllib.request
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

from studio.core.errors import StudioError
from studio.learners.schedule import COST_FIELDS, LearnerCosts

HZ = 20.0
"""`studio serve`'s default control rate (ServeConfig.hz): the step the costs are per."""
HOLD_EVERY, HOLD_FOR = 2.0, 0.5
"""ArrowRight is held for HOLD_FOR s in every HOLD_EVERY s, as the built-in table was measured."""
KEY = "ArrowRight"
SETTLE_SECONDS = 2.0
"""After the world model's first iteration, this long before the measured window opens."""
START_SECONDS = 180.0
"""How long the server may take to answer and its learner to begin training the world model."""
LEARNER_PARTS = ("world_model", "policy", "publish", "idle")
DEFAULT_SECONDS = 60.0


# -- the arithmetic: two /api/status readings -> the learner's figures -> LearnerCosts ----------------
def _number(value) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) else None


def _dig(mapping, *keys):
    for key in keys:
        if not isinstance(mapping, dict):
            return None
        mapping = mapping.get(key)
    return mapping


def _difference(end, start) -> float | None:
    end, start = _number(end), _number(start)
    return None if end is None or start is None else end - start


def _ratio(numerator, denominator) -> float | None:
    return None if numerator is None or not denominator else numerator / denominator


@dataclasses.dataclass(frozen=True)
class LearnerReading:
    """What a served session's learner did between two /api/status readings ``seconds`` apart."""

    seconds: float | None
    steps: int | None
    shares: dict
    """The learner's wall time by part (LEARNER_PARTS) over ``seconds`` (None where not reported)."""
    wm_per_step: float | None
    updates_per_step: float | None
    rows_per_step: float | None
    update_ms: float | None
    """Wall ms per policy update by the learner's own timer (features excluded); None: not timed or none ran."""
    row_ms: float | None
    """Wall ms per recomputed feature row by the learner's own timer; None: not timed or none ran."""

    @classmethod
    def between(cls, start: dict, end: dict, seconds: float, steps: float | None = None) -> LearnerReading:
        """From two /api/status answers ``seconds`` apart; ``steps``: the control steps between them
        (default: the difference of their ``step``)."""
        if steps is None:
            steps = _difference(end.get("step"), start.get("step")) or 0

        def delta(*keys):
            return _difference(_dig(end, "learner", *keys), _dig(start, "learner", *keys))

        def per_ms(spent: str, count: str) -> float | None:
            value = _ratio(delta(spent), delta(count))
            return None if value is None else value * 1000.0

        return cls(
            seconds=seconds,
            steps=int(steps),
            shares={part: _ratio(delta("seconds", part), seconds) for part in LEARNER_PARTS},
            wm_per_step=_ratio(delta("wm_iterations"), steps),
            updates_per_step=_ratio(delta("policy_updates"), steps),
            rows_per_step=_ratio(delta("features_computed"), steps),
            update_ms=per_ms("update_seconds", "policy_updates"),
            row_ms=per_ms("feature_seconds", "features_computed"),
        )

    def costs(self, period_ms: float = 1000.0 / HZ) -> LearnerCosts:
        """``LearnerCosts.measured`` of this reading (a StudioError where it cannot be worked out)."""
        return LearnerCosts.measured(
            period_ms=period_ms,
            shares={k: v or 0.0 for k, v in self.shares.items()},
            wm_per_step=self.wm_per_step or 0.0,
            updates_per_step=self.updates_per_step or 0.0,
            rows_per_step=self.rows_per_step or 0.0,
            update_ms=self.update_ms,
            row_ms=self.row_ms,
        )

    def to_dict(self) -> dict:
        """The figures under the names benchmarks/realtime.py's JSON gives them."""
        return {
            "seconds": self.seconds,
            "steps": self.steps,
            "learner_seconds": dict(self.shares),
            "wm_updates_per_step": self.wm_per_step,
            "policy_updates_per_step": self.updates_per_step,
            "features_computed_per_step": self.rows_per_step,
            "policy_update_ms": self.update_ms,
            "feature_row_ms": self.row_ms,
        }


def machine() -> str:
    """Architecture, CPU model and core count, e.g. "x86_64 AMD EPYC 7B13, 2 cores"."""
    name = "unknown CPU"
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    if name == "unknown CPU" and platform.processor():
        name = platform.processor()
    return f"{platform.machine()} {name}, {os.cpu_count()} cores"


def _git_commit() -> str | None:
    """The commit of the studio checkout this runs from (None: an installed package, or no git)."""
    checkout = Path(__file__).resolve().parents[2]
    try:
        done = subprocess.run(
            ["git", "rev-parse", "--show-toplevel", "HEAD"], cwd=checkout, capture_output=True, text=True, timeout=5, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    lines = done.stdout.split()
    if done.returncode != 0 or len(lines) != 2 or Path(lines[0]).resolve() != checkout:
        return None  # not a checkout of studio itself (a package installed inside some other repository)
    return lines[1]


def _clean(value):
    """JSON-ready: NaN and infinities become None."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def costs_record(costs: LearnerCosts, reading: LearnerReading, *, command: str, extra: dict | None = None) -> dict:
    """The costs file's content: the six costs (``learner_costs_from`` reads these) and ``measured``:
    where, when and how, with the learner's figures they were worked out from."""
    try:
        versions = {name: metadata.version(name) for name in ("studio", "torch")}
    except metadata.PackageNotFoundError:
        versions = {}
    return {
        **costs.to_dict(),
        "measured": {
            "command": command,
            "date": datetime.now(UTC).isoformat(timespec="seconds"),
            "machine": machine(),
            "host": platform.node(),
            "python": platform.python_version(),
            **versions,
            **({"git_commit": commit} if (commit := _git_commit()) else {}),
            **reading.to_dict(),
            **(extra or {}),
        },
    }


def check_costs_path(path: Path) -> None:
    """A StudioError now, before the measurement, where ``path`` cannot take the costs file."""
    path = Path(path)
    if path.is_dir():
        raise StudioError(f"--out {path} is a folder; give a file name, e.g. {path / 'learner-costs.json'}")
    parent = path.parent
    if not parent.is_dir():
        raise StudioError(f"--out {path}: its folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise StudioError(f"--out {path} is not writable")


def write_costs(path: Path, record: dict) -> None:
    """Write ``record`` to ``path`` as JSON, whole or not at all (a temporary file beside it, renamed)."""
    path = Path(path)
    text = json.dumps(_clean(record), indent=1, allow_nan=False) + "\n"
    temporary = None
    try:
        with tempfile.NamedTemporaryFile("w", encoding="utf-8", dir=path.parent, prefix=f".{path.name}.", delete=False) as f:
            temporary = Path(f.name)
            f.write(text)
        os.replace(temporary, path)
    except OSError as exc:
        if temporary is not None:
            with contextlib.suppress(OSError):
                temporary.unlink()
        raise StudioError(f"--out {path}: cannot be written ({exc.strerror or exc})") from None


# -- the page's load, from this process -----------------------------------------------------------------
class PageClient:
    """The sockets the studio page opens, used as the page uses them (see the module docstring): the
    frames received and decoded, viser's updates received, the key pressed and released."""

    def __init__(self, *, port: int, api_port: int, token: str) -> None:
        from websockets.sync.client import connect

        self.frames = self.frame_bytes = self.viser_bytes = self.errors = 0
        self.keys: dict = {}
        self.problems: list[str] = []
        self._stopping = threading.Event()
        self._held = False
        origin = f"http://127.0.0.1:{port}"
        key = urllib.parse.quote(token)
        common = dict(origin=origin, proxy=None, open_timeout=30)
        try:
            self._viser = connect(
                f"ws://127.0.0.1:{port}/",
                subprotocols=[f"viser-v{metadata.version('viser')}"],
                max_size=None,
                **common,
            )
            self._frames = connect(f"ws://127.0.0.1:{api_port}/ws/frames?token={key}", max_size=None, **common)
            self._browser = connect(f"ws://127.0.0.1:{api_port}/ws/browser?client=calibrate&token={key}", **common)
        except Exception as exc:  # noqa: BLE001 (refused, timed out, a bad handshake: all say the same)
            self.close()
            raise StudioError(f"could not open the page's connections to the server: {exc}") from None
        self._threads = [
            threading.Thread(target=self._read, args=(self._viser, self._on_viser), name="calibrate-viser", daemon=True),
            threading.Thread(target=self._read, args=(self._frames, self._on_frame), name="calibrate-frames", daemon=True),
            threading.Thread(target=self._read, args=(self._browser, self._on_browser), name="calibrate-keys", daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    def _read(self, connection, handle) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            for message in connection:
                handle(message)
        except ConnectionClosed:
            pass
        except Exception as exc:  # noqa: BLE001 (a reader's failure is reported, not raised in its thread)
            self.problems.append(f"{type(exc).__name__}: {exc}")
        if not self._stopping.is_set():
            self.problems.append("the server closed one of the page's connections")

    def _on_viser(self, message) -> None:
        self.viser_bytes += len(message)

    def _on_frame(self, message) -> None:
        from studio.ui.frames import decode_frames

        if isinstance(message, bytes):
            decode_frames(message)  # the page decodes the JPEG and draws the gray frames, every packet
            self.frames += 1
            self.frame_bytes += len(message)

    def _on_browser(self, message) -> None:
        answer = json.loads(message)
        if answer.get("type") == "controls":
            self.keys = answer.get("keys") or {}
        elif answer.get("type") == "error":
            self.errors += 1
            self.problems.append(f"the server refused a key message: {answer.get('message')}")

    def _send(self, kind: str) -> None:
        self._browser.send(json.dumps({"type": kind, "control": KEY, "source": "keyboard", "t": time.time() * 1000.0}))

    @property
    def held(self) -> bool:
        return self._held

    def hold(self, down: bool) -> None:
        """Press (``down``) or release the key, once each way, as the page does."""
        if down != self._held:
            self._send("press" if down else "release")
            self._held = down

    def close(self) -> None:
        self._stopping.set()
        if self._held:
            with contextlib.suppress(Exception):
                self.hold(False)
        for name in ("_browser", "_frames", "_viser"):
            connection = getattr(self, name, None)
            if connection is not None:
                with contextlib.suppress(Exception):
                    connection.close()
        for thread in getattr(self, "_threads", ()):
            thread.join(timeout=5)


class OtherLoad:
    """The CPU the rest of the machine used over the measured window, in cores: all busy time (Linux's
    /proc/stat) less this process's and the server's (with the processes it starts, followed by sampling
    every second, so that one which ends in the window keeps its last count), and the time a hypervisor
    took (steal). None where /proc is not there (macOS)."""

    FIELDS = 8  # user nice system idle iowait irq softirq steal

    def __init__(self, roots: tuple[int, ...]) -> None:
        self.roots = roots
        self.first: dict[tuple[int, int], int] = {}
        self.last: dict[tuple[int, int], int] = {}
        self.began = False
        self.start = self.end = None

    @staticmethod
    def _machine() -> tuple[int, int] | None:
        """(busy ticks without steal, steal ticks) of all CPUs so far."""
        try:
            fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1 : 1 + OtherLoad.FIELDS]]
        except (OSError, ValueError):
            return None
        if len(fields) < OtherLoad.FIELDS:
            return None
        user, nice, system, _idle, _iowait, irq, softirq, steal = fields
        return user + nice + system + irq + softirq, steal

    def _ours(self) -> dict[tuple[int, int], int]:
        """(pid, start time) -> CPU ticks of the roots and all their descendants now."""
        table = {}
        for entry in os.listdir("/proc"):
            if not entry.isdigit():
                continue
            try:
                text = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            fields = text[text.rindex(")") + 2 :].split()
            table[int(entry)] = (int(fields[1]), int(fields[19]), int(fields[11]) + int(fields[12]))  # ppid, start, utime+stime
        found, todo = set(), [pid for pid in self.roots if pid in table]
        found.update(todo)
        children: dict[int, list[int]] = {}
        for pid, (ppid, _start, _ticks) in table.items():
            children.setdefault(ppid, []).append(pid)
        while todo:
            for child in children.get(todo.pop(), ()):
                if child not in found:
                    found.add(child)
                    todo.append(child)
        return {(pid, table[pid][1]): table[pid][2] for pid in found}

    def sample(self) -> None:
        with contextlib.suppress(OSError, ValueError, IndexError):
            for key, ticks in self._ours().items():
                self.first.setdefault(key, 0 if self.began else ticks)
                self.last[key] = ticks

    def begin(self) -> None:
        self.sample()
        self.began, self.start = True, (time.monotonic(), self._machine())

    def finish(self) -> None:
        self.sample()
        self.end = (time.monotonic(), self._machine())

    def cores(self) -> tuple[float | None, float | None]:
        """(other programs' cores, stolen cores) over the window."""
        if self.start is None or self.end is None or self.start[1] is None or self.end[1] is None:
            return None, None
        seconds = self.end[0] - self.start[0]
        if seconds <= 0:
            return None, None
        tick = os.sysconf("SC_CLK_TCK")
        ours = sum(self.last[key] - self.first[key] for key in self.last)
        busy, steal = (end - start for end, start in zip(self.end[1], self.start[1]))
        return max(0.0, (busy - ours) / tick / seconds), steal / tick / seconds


# -- the served session ----------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


_LOCAL = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # loopback: never through an http_proxy


def _status(api_port: int) -> dict:
    with _LOCAL.open(f"http://127.0.0.1:{api_port}/api/status", timeout=10) as response:
        return json.loads(response.read())


class ServedSession:
    """`studio serve` (pendulum, D-COACH, defaults) in a process of its own, recording into a temporary
    folder; stopped (SIGTERM, then SIGKILL) and the folder removed on the way out."""

    def __init__(self) -> None:
        self.folder = Path(tempfile.mkdtemp(prefix="studio-calibrate-"))
        self.port, self.api_port = _free_port(), _free_port()
        while self.api_port == self.port:
            self.api_port = _free_port()
        self.log_path = self.folder / "serve.log"
        command = [sys.executable, "-m", "studio.cli", "serve", "--env", "pendulum", "--method", "dcoach"]
        command += ["--port", str(self.port), "--api-port", str(self.api_port), "--sessions", str(self.folder / "sessions")]
        self.command = command
        environment = {k: v for k, v in os.environ.items() if k != "STUDIO_TOKEN"}  # the default server: no --token
        with open(self.log_path, "wb") as log:
            self.process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=environment)

    def log_tail(self) -> str:
        try:
            return self.log_path.read_bytes()[-2000:].decode(errors="replace").strip()
        except OSError:
            return ""

    def failed(self, what: str) -> StudioError:
        code = self.process.poll()
        ended = f" (it ended with exit code {code})" if code is not None else ""
        tail = self.log_tail()
        return StudioError(f"{what}{ended}" + (f"; its output ends:\n{tail}" if tail else ""))

    def status(self) -> dict:
        try:
            return _status(self.api_port)
        except (OSError, ValueError) as exc:
            raise self.failed(f"the served session stopped answering ({exc})") from None

    def started(self, deadline: float) -> tuple[dict, str]:
        """The first /api/status answer and the page's key, once the server gives both."""
        while True:
            if self.process.poll() is not None:
                raise self.failed("`studio serve` did not start")
            try:
                first = _status(self.api_port)
            except (OSError, ValueError):
                first = None
            try:
                printed = self.log_path.read_text(errors="replace")
            except OSError:
                printed = ""
            found = re.search(r"studio: serving http://\S+\?token=(\S+)", printed)
            if first is not None and first.get("session") and found:
                return first, urllib.parse.unquote(found.group(1))
            if time.monotonic() > deadline:
                raise self.failed(f"`studio serve` did not start within {START_SECONDS:.0f} s")
            time.sleep(0.25)

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        shutil.rmtree(self.folder, ignore_errors=True)


@dataclasses.dataclass(frozen=True)
class Calibration:
    """A measurement's outcome: the costs, the reading they came from, and the run's other figures."""

    costs: LearnerCosts
    reading: LearnerReading
    figures: dict
    """steps and frames per second, presses, warm-up seconds, the server's loop priority, ..."""

    def record(self, command: str) -> dict:
        return costs_record(self.costs, self.reading, command=command, extra=self.figures)

    def table(self) -> list[str]:
        """The measured costs beside the built-in ones, one line each."""
        default = LearnerCosts()
        rows = [("cost (ms)", "measured here", "built-in", "here / built-in")]
        for name in COST_FIELDS:
            here, built_in = getattr(self.costs, name), getattr(default, name)
            rows.append((name, f"{here:.2f}", f"{built_in:.2f}", f"{here / built_in:.2f}"))
        widths = [max(len(row[i]) for row in rows) for i in range(4)]
        lines = ["  ".join(cell.ljust(w) if i == 0 else cell.rjust(w) for i, (cell, w) in enumerate(zip(row, widths))) for row in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        return lines


def measure(seconds: float = DEFAULT_SECONDS, *, progress: bool = True) -> Calibration:
    """Serve the pendulum with D-COACH, open the page's connections, hold the key HOLD_FOR s in every
    HOLD_EVERY s, and work out the learner costs of ``seconds`` of it (after the warm-up)."""
    from tqdm import tqdm

    if not (math.isfinite(seconds) and seconds >= HOLD_EVERY):
        raise StudioError(
            f"--seconds must be a number >= {HOLD_EVERY:g} (one {HOLD_FOR:g} s hold in every {HOLD_EVERY:g} s), got {seconds}"
        )
    began = time.monotonic()
    server = ServedSession()
    page = None
    say = (lambda text: print(f"studio calibrate: {text}", file=sys.stderr, flush=True)) if progress else (lambda text: None)
    try:
        say("starting `studio serve` (pendulum, D-COACH) and waiting for its learner to begin training")
        deadline = time.monotonic() + START_SECONDS
        _first, token = server.started(deadline)
        page = PageClient(port=server.port, api_port=server.api_port, token=token)
        # the page's warm-up: connected, the key known, the world model training, then a moment more
        while True:
            if page.problems:
                raise server.failed("; ".join(page.problems))
            now = server.status()
            if now.get("error"):
                raise server.failed(f"the learner failed: {now['error']}")
            if KEY in page.keys and (_number(_dig(now, "learner", "wm_iterations")) or 0) > 0:
                break
            if time.monotonic() > deadline:
                raise server.failed(f"the learner did not begin training the world model within {START_SECONDS:.0f} s")
            time.sleep(0.25)
        time.sleep(SETTLE_SECONDS)
        warmup = time.monotonic() - began
        start = server.status()
        t0 = time.monotonic()
        frames0, bytes0, viser0 = page.frames, page.frame_bytes, page.viser_bytes
        others = OtherLoad((os.getpid(), server.process.pid))
        others.begin()
        presses = 0
        bar = tqdm(
            total=round(seconds),
            unit="s",
            desc="studio calibrate: measuring (key held 0.5 s in every 2 s)",
            disable=not progress,
            file=sys.stderr,
            bar_format="{desc}: {bar} {n_fmt}/{total_fmt} s",
        )
        shown = 0
        while (elapsed := time.monotonic() - t0) < seconds:
            down = (elapsed % HOLD_EVERY) < HOLD_FOR
            if down and not page.held:
                presses += 1
            page.hold(down)
            if page.problems:
                raise server.failed("; ".join(page.problems))
            if server.process.poll() is not None:
                raise server.failed("`studio serve` ended during the measurement")
            if int(elapsed) > shown:
                bar.update(min(int(elapsed), bar.total) - shown)
                shown = min(int(elapsed), bar.total)
                others.sample()
            # wake at the next hold edge, or within 0.25 s for the bar
            phase = elapsed % HOLD_EVERY
            edge = HOLD_FOR - phase if phase < HOLD_FOR else HOLD_EVERY - phase
            time.sleep(max(0.001, min(edge, 0.25, seconds - elapsed)))
        page.hold(False)
        end = server.status()
        window = time.monotonic() - t0
        others.finish()
        bar.update(bar.total - shown)
        bar.close()
        if end.get("error"):
            raise server.failed(f"the learner failed: {end['error']}")
        frames, frame_bytes, viser_bytes = page.frames - frames0, page.frame_bytes - bytes0, page.viser_bytes - viser0
    finally:
        if page is not None:
            page.close()
        server.close()
    reading = LearnerReading.between(start, end, window)
    if reading.steps <= 0:
        raise StudioError("the served session made no control steps in the measured window")
    costs = reading.costs(1000.0 / HZ)
    other_cores, stolen_cores = others.cores()
    figures = {
        "env": "pendulum",
        "method": "dcoach",
        "hz": HZ,
        "hold_every": HOLD_EVERY,
        "hold_for": HOLD_FOR,
        "presses": presses,
        "steps_per_second": reading.steps / window,
        "frames_per_second": frames / window,
        "stream_kib_per_second": frame_bytes / window / 1024.0,
        "viser_kib_per_second": viser_bytes / window / 1024.0,
        "warmup_seconds": warmup,
        "loop_priority": start.get("loop_priority"),
        "other_programs_cores": other_cores,
        "stolen_cores": stolen_cores,
        "page": "in-process client of /ws/frames, viser's websocket and /ws/browser (no browser drawing)",
    }
    return Calibration(costs=costs, reading=reading, figures=figures)
