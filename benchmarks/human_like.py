"""A human-like teacher on the real keyboard path: `studio serve` at 20 Hz with its page open in
headless Chromium, and a script that presses and releases the arrow keys in that page the way a
person would, then the learned policy evaluated alone as benchmarks/realtime_learning.py does.

    python benchmarks/human_like.py [--reaction-ms 300] [--decide-hz 10] [--hold-ms 200] [--error-prob P]
                                    [--steps 7000] [--env pendulum] [--method dcoach] [--seed 0] [--out DIR]
                                    [--no-eval] [--server-arg=--flag=value ...]

The teacher reads the true state from the API's /ws/teacher websocket (the server runs with
--allow-scripted-teacher so that the step announcements carry it) and never answers there: its
corrections take the page's way, Playwright's keyboard.down / keyboard.up in the page -> studio.js
-> /ws/browser -> the session's FeedbackChannel, exactly as a person's key presses do. What makes
it person-like:

    reaction    it sees each announced state --reaction-ms late: announcements are queued with the
                time they arrived, and a decision judges the newest one at least that old
    decisions   --decide-hz times a second (a person does not re-decide every 50 ms step)
    holds       a press is held at least --hold-ms, however soon the teacher changes its mind
    attention   at each decision it intervenes with probability alpha * exp(-lambda * t), t the
                judged step counted from the one it began teaching at: the simulated teacher's
                attention (TeacherConfig.alpha and .decay, the env's defaults: 0.6 and 3e-4 for the
                pendulum); inattentive, it lets go
    mistakes    with probability --error-prob a new press goes the wrong way
    undo        with probability --undo-prob a wrong press is noticed: --undo-ms after its release
                the teacher presses Backspace, the page's undo, which takes back the corrections of
                the last 3 s (the right ones among them too)
    expertise   the env's oracle (studio.teachers.oracles) on the judged state, compared with the
                agent's action announced for that step: D-COACH holds the arrow of
                sign(a_oracle - a_agent) where the gap exceeds the simulated teacher's dead band
                (0.1); HG-DAgger holds the arrow of the oracle's own direction (a takeover, full
                torque that way) where the gap exceeds its takeover threshold (0.2)

A press that is still wanted at the next decision is held on (one press, one mistake draw); any
other answer releases it (once held --hold-ms) and, if it wants the other arrow, presses that.
Envs with one action dimension on the left/right arrows (pendulum, mountaincar).

It teaches --steps steps from the step the page is ready at (the session steps from the moment
the server is up, 10-30 s before, untaught: the summary's first_taught_step; the session's total
is its steps). Then the key is let go, the page closed and the server sent SIGTERM; the session's
last checkpoint is evaluated with realtime_learning.py's `evaluate_checkpoint` (simulate's
evaluation seeds, normalised by the oracle's and a random policy's returns). Writes
DIR/presses.jsonl (one line per press: the state it judged, when it was decided, pressed and
released, which way and whether that was a mistake) and DIR/summary.json, and prints one summary
line; a progress line goes to stderr every 30 s.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))

from realtime_learning import evaluate_checkpoint, evaluation_fields, start_serve, status  # noqa: E402

from studio.core.methods import PERSON_METHODS  # noqa: E402

ENVS = ("pendulum", "mountaincar")  # one action dimension, on ArrowLeft / ArrowRight
PROGRESS_SECONDS = 30.0


@dataclass(frozen=True)
class HumanOptions:
    """How the human-like teacher behaves (the command line's options; the rest from TeacherConfig)."""

    reaction_ms: float = 300.0
    decide_hz: float = 10.0
    hold_ms: float = 200.0
    error_prob: float = 0.0
    undo_prob: float = 0.0
    undo_ms: float = 700.0
    seed: int = 0
    alpha: float = 0.6  # TeacherConfig.alpha: attention at t = 0
    decay: float = 3e-4  # TeacherConfig.decay (lambda), per step
    deadband: float = 0.1  # TeacherConfig.deadband: D-COACH's smallest gap worth a press
    takeover_threshold: float = 0.2  # TeacherConfig.takeover_threshold: HG-DAgger's

    @classmethod
    def for_env(cls, env: str, **values) -> HumanOptions:
        """These options with the env's simulated-teacher attention, dead band and threshold."""
        from studio.core.config import task_defaults

        teacher = task_defaults(env).teacher
        return cls(
            alpha=teacher.alpha, decay=teacher.decay, deadband=teacher.deadband, takeover_threshold=teacher.takeover_threshold, **values
        )


class StateFeed:
    """The teacher websocket, read in a thread: the hello, and every announced step with the time it
    arrived (time.monotonic() and time.time()). It only listens; nothing is ever sent back."""

    def __init__(self, api_port: int, client: str = "human-like") -> None:
        from websockets.sync.client import connect

        self._ws = connect(f"ws://127.0.0.1:{api_port}/ws/teacher?client={client}", open_timeout=10, max_size=8 << 20)
        self.hello = json.loads(self._ws.recv(timeout=10))
        if self.hello.get("type") != "hello":
            raise SystemExit(f"the teacher websocket sent {self.hello!r:.200} instead of its hello")
        if not self.hello.get("state"):
            raise SystemExit("the server sends no true state: start it with --allow-scripted-teacher")
        self.queue: collections.deque = collections.deque()  # (monotonic, wall, step message), oldest first
        self.latest_step = int(self.hello.get("step") or 0)
        self.ended = False
        self._thread = threading.Thread(target=self._read, name="human-like-feed", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            for text in self._ws:
                arrived, wall = time.monotonic(), time.time()
                message = json.loads(text)
                if message.get("type") == "step":
                    self.queue.append((arrived, wall, message))
                    self.latest_step = message["step"]
                elif message.get("type") == "end":
                    break
        except (ConnectionClosed, OSError):
            pass
        self.ended = True

    def seen(self, before: float):
        """The newest announcement that arrived at or before ``before`` (monotonic), or None; older
        ones are dropped (a decision never judges a state older than it has to)."""
        queue = self.queue
        while len(queue) >= 2 and queue[1][0] <= before:
            queue.popleft()
        return queue[0] if queue and queue[0][0] <= before else None

    def close(self) -> None:
        self._ws.close()
        self._thread.join(timeout=5)


class HumanTeacher:
    """Decides and presses: the keys go through ``page`` (a Playwright page showing the studio).

    Args:
        page: the studio's page, connected (window.__studio.connected).
        feed: the true states as announced (StateFeed).
        env, method: the session's (one of PERSON_METHODS: relative presses, or hg_dagger's take-overs).
        options: reaction, decision rate, hold, mistakes, attention.
        log: where each finished press is written as one JSON line (or None).
    """

    def __init__(self, page, feed: StateFeed, env: str, method: str, options: HumanOptions, log=None) -> None:
        from studio.runtime.keys import KEYS_PER_DIMENSION
        from studio.teachers import load_oracle
        from studio.teachers.mirror import MirrorEnv

        if env not in ENVS:
            raise SystemExit(f"--env {env!r}: the human-like teacher presses left/right only ({', '.join(ENVS)})")
        if method not in PERSON_METHODS:
            raise SystemExit(f"--method {method!r}: a person teaches {', '.join(PERSON_METHODS)}")
        self.page, self.feed, self.method, self.options, self.log = page, feed, method, options, log
        self.mirror = MirrorEnv(env, feed.hello.get("episode_steps"))
        self.oracle = load_oracle(None, env)
        self.keys = dict(zip((-1, 1), KEYS_PER_DIMENSION[0]))  # direction -> key
        self.rng = np.random.default_rng([options.seed, 4])  # two draws per decision, whatever happens
        self.undo_rng = np.random.default_rng([options.seed, 5])  # one draw per wrong press
        self.undo_at: float | None = None  # when (monotonic) the noticed mistake is taken back
        self.undo_times: list[float] = []  # wall times of the Backspace presses
        self.held: dict | None = None  # the press being held
        self.presses = self.wrong_presses = self.decisions = self.attentive = 0
        self.held_seconds = 0.0
        self.first_step = feed.latest_step  # attention decays from the step the teacher began at (run sets it)

    def oracle_action(self, state) -> float:
        """The oracle's action on ``state``, normalised to [-1, 1]."""
        self.mirror.set_state(state)
        return float(self.mirror.normalize_action(self.oracle(self.mirror.env))[0])

    def intent(self, message: dict) -> tuple[int, float]:
        """Which way the teacher's own expert would press on this announcement (0: not at all), and
        the oracle's action it came from."""
        if message.get("evaluating"):
            return 0, math.nan  # the policy acts alone
        oracle = self.oracle_action(message["state"])
        gap = oracle - float(message["agent_action"][0])
        if self.method == "hg_dagger":
            return (int(np.sign(oracle) or np.sign(gap)) if abs(gap) > self.options.takeover_threshold else 0), oracle
        return (int(np.sign(gap)) if abs(gap) > self.options.deadband else 0), oracle

    def decide(self, now: float) -> dict | None:
        """This decision's wish: a press (its intended and pressed direction, and what it judged) or None."""
        attend, err = self.rng.random(2)
        self.decisions += 1
        seen = self.feed.seen(now - self.options.reaction_ms / 1000.0)
        if seen is None:
            return None
        arrived, arrived_wall, message = seen
        t = max(0, message["step"] - max(self.first_step, int(message.get("stage_start", 0))))
        if attend >= self.options.alpha * math.exp(-self.options.decay * t):
            return None  # looking away
        self.attentive += 1
        direction, oracle = self.intent(message)
        if direction == 0:
            return None
        if self.held is not None and self.held["intended"] == direction:
            return self.held  # still wanted: held on, the same press
        wrong = bool(err < self.options.error_prob)
        return {
            "intended": direction,
            "direction": -direction if wrong else direction,
            "wrong": wrong,
            "judged_step": message["step"],
            "judged_arrived": arrived_wall,
            "judged_agent_action": message["agent_action"][0],
            "judged_oracle_action": oracle,
            "decided": time.time(),
        }

    def _release(self) -> None:
        held, self.held = self.held, None
        self.page.keyboard.up(held["key"])
        held["released"] = time.time()
        self.held_seconds += held["released"] - held["pressed"]
        if held["wrong"] and self.undo_rng.random() < self.options.undo_prob and self.undo_at is None:
            self.undo_at = time.monotonic() + self.options.undo_ms / 1000.0
            held["undo_planned"] = True
        if self.log is not None:
            self.log.write(json.dumps({k: v for k, v in held.items() if k != "down_at"}) + "\n")
            self.log.flush()

    def _press(self, wish: dict) -> None:
        wish = {**wish, "n": self.presses, "key": self.keys[wish["direction"]], "pressed": time.time()}
        self.page.keyboard.down(wish["key"])
        wish["down_at"] = time.monotonic()
        wish["down_returned"] = time.time()
        self.held = wish
        self.presses += 1
        self.wrong_presses += wish["wrong"]

    def _undo(self) -> None:
        self.page.keyboard.press("Backspace")
        self.undo_times.append(time.time())
        self.undo_at = None

    def _apply(self, wish: dict | None) -> None:
        if self.held is not None:
            self._release()
        if wish is not None:
            self._press(wish)

    def run(self, steps: int, progress=None) -> None:
        """Teach for ``steps`` steps from the session's current one (or until it ends); attention
        decays from here. ``progress(teacher)`` is called every 30 s. Lets go of any key on the way out."""
        self.first_step = self.feed.latest_step
        until_step = self.first_step + steps
        period = 1.0 / self.options.decide_hz
        hold = self.options.hold_ms / 1000.0
        next_decision = time.monotonic()
        pending = None  # (wish,): a change of mind that waits for the held press's minimum hold
        last_progress = last_check = time.monotonic()
        try:
            while self.feed.latest_step < until_step and not self.feed.ended:
                now = time.monotonic()
                if now >= next_decision:
                    wish = self.decide(now)
                    next_decision += period * max(1, math.floor((now - next_decision) / period) + 1)  # a missed decision is skipped
                    if wish is self.held:
                        pending = None
                    elif self.held is None or now - self.held["down_at"] >= hold:
                        pending = None
                        self._apply(wish)
                    else:
                        pending = (wish,)
                if pending is not None and time.monotonic() - self.held["down_at"] >= hold:
                    self._apply(pending[0])
                    pending = None
                if self.undo_at is not None and time.monotonic() >= self.undo_at:
                    self._undo()
                now = time.monotonic()
                if progress is not None and now - last_progress >= PROGRESS_SECONDS:
                    last_progress = now
                    progress(self)
                if now - last_check >= 2.0:  # also drains the Playwright driver's events
                    last_check = now
                    if not self.page.evaluate("window.__studio.connected"):
                        raise SystemExit("the page lost its /ws/browser connection")
                wake = next_decision if pending is None else min(next_decision, self.held["down_at"] + hold)
                if self.undo_at is not None:
                    wake = min(wake, self.undo_at)
                time.sleep(max(0.0, min(wake - time.monotonic(), 0.05)))
        finally:
            if self.held is not None:
                time.sleep(max(0.0, self.held["down_at"] + hold - time.monotonic()))  # the last press too
                self._release()


def lscpu_model() -> str:
    """The CPU's model name as lscpu gives it."""
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    from record import cpu_name

    return cpu_name()


def git_commit() -> str | None:
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(
            ["git", "--no-optional-locks", "status", "--porcelain", "--untracked-files=no"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=30,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{commit}{' (with uncommitted changes)' if dirty else ''}" if commit else None


def press_landings(folder: Path, client: str, presses: list[dict]) -> list[dict]:
    """Where each press landed, from the session's own records: the k-th press ``client`` sent
    (events.jsonl) is the k-th press logged; its ``applied`` events (same t_client) name the steps
    it corrected. Per press: first and last step, step count, and the first step's start minus the
    judged step's start (seconds; both the server's time.time())."""
    from studio.sessions.catalog import read_events
    from studio.sessions.folder import read_columns

    events = read_events(folder)
    sent = [e for e in events if e["type"] == "press" and e.get("client") == client]
    applied = collections.defaultdict(list)
    for e in events:
        if e["type"] == "applied" and e.get("client") == client and e.get("used"):
            applied[(e["control"], e["t_client"])].append(e["step"])
    columns = read_columns(folder, ("step", "wall"))
    wall = dict(zip(columns["step"].tolist(), columns["wall"].tolist()))
    result = []
    for press, event in zip(presses, sent):
        steps = sorted(applied.get((event["control"], event["t_client"]), []))
        first = steps[0] if steps else None
        lag = wall[first] - wall[press["judged_step"]] if first in wall and press["judged_step"] in wall else None
        result.append(
            {
                "n": press["n"],
                "control": event["control"],
                "first_step": first,
                "last_step": steps[-1] if steps else None,
                "steps": len(steps),
                "lag_s": lag,
            }
        )
    return result


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 2)[2], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--reaction-ms",
        type=float,
        default=300.0,
        help="how late the teacher sees each state: a decision judges the newest announced state at least this old (default: 300)",
    )
    parser.add_argument("--decide-hz", type=float, default=10.0, help="decisions a second (default: 10)")
    parser.add_argument("--hold-ms", type=float, default=200.0, help="the shortest a press is held, in ms (default: 200)")
    parser.add_argument("--error-prob", type=float, default=0.0, help="probability that a new press goes the wrong way (default: 0)")
    parser.add_argument(
        "--undo-prob",
        type=float,
        default=0.0,
        help="probability that a wrong press is noticed and taken back with the page's undo (default: 0)",
    )
    parser.add_argument(
        "--undo-ms", type=float, default=700.0, help="how long after a noticed wrong press's release Backspace comes, in ms (default: 700)"
    )
    parser.add_argument(
        "--steps", type=int, default=7000, help="control steps to teach, from the step the page is ready at (7000 = 5 min 50 s at 20 Hz)"
    )
    parser.add_argument(
        "--env", default="pendulum", choices=ENVS, help="the task (one action dimension on the left/right arrows; default: pendulum)"
    )
    parser.add_argument(
        "--method",
        default="dcoach",
        choices=PERSON_METHODS,
        help="dcoach: a held arrow pushes the action that way; hg_dagger: a held arrow takes over (default: dcoach)",
    )
    parser.add_argument("--seed", type=int, default=0, help="the session's seed and the teacher's draws (default: 0)")
    parser.add_argument("--eval-episodes", type=int, default=3, help="evaluation episodes of the final policy (default: 3)")
    parser.add_argument("--no-eval", action="store_true", help="skip the evaluation of the final checkpoint (tests)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: a new temporary folder)")
    parser.add_argument(
        "--server-arg",
        action="append",
        default=[],
        metavar="ARG",
        help="appended to the `studio serve` command line (repeatable; write --server-arg=--flag=value)",
    )
    args = parser.parse_args()
    if args.steps < 20:
        parser.error("--steps must be >= 20")
    if not (0.0 <= args.error_prob <= 1.0) or not (0.0 <= args.undo_prob <= 1.0):
        parser.error("--error-prob and --undo-prob must be in [0, 1]")
    if args.undo_ms < 0:
        parser.error("--undo-ms must be >= 0")
    if args.decide_hz <= 0 or args.reaction_ms < 0 or args.hold_ms < 0:
        parser.error("--decide-hz must be > 0, --reaction-ms and --hold-ms >= 0")
    options = HumanOptions.for_env(
        args.env,
        reaction_ms=args.reaction_ms,
        decide_hz=args.decide_hz,
        hold_ms=args.hold_ms,
        error_prob=args.error_prob,
        undo_prob=args.undo_prob,
        undo_ms=args.undo_ms,
        seed=args.seed,
    )
    out = args.out or Path(tempfile.mkdtemp(prefix="studio-humanlike-"))
    out.mkdir(parents=True, exist_ok=True)
    sessions = out / "sessions"

    from helpers import CHROMIUM, CHROMIUM_FLAGS, free_port, served_page

    from studio.sessions.catalog import read_events, read_metadata, withdrawn_steps
    from studio.sessions.folder import read_columns

    port, api_port = free_port(), free_port()
    started_wall = time.time()
    server = start_serve(args, out, sessions, port, api_port)
    playwright = context = feed = teacher = None
    try:
        from playwright.sync_api import sync_playwright

        # Chromium starts while the server does: the session steps (untaught) from the moment it is up
        playwright = sync_playwright().start()
        context = playwright.chromium.launch_persistent_context(
            tempfile.mkdtemp(prefix="studio-humanlike-chromium-"),
            executable_path=CHROMIUM,
            headless=True,
            args=CHROMIUM_FLAGS,
            viewport={"width": 1600, "height": 1000},
        )
        page = context.new_page()
        print(f"Chromium up {time.time() - started_wall:.0f} s after the start", file=sys.stderr, flush=True)
        deadline = time.monotonic() + 120
        while (first := status(api_port)) is None:
            if server.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"studio serve did not start: see {out / 'serve.log'}")
            time.sleep(0.5)
        page_url = served_page(out / "serve.log")
        if page_url is None:
            raise SystemExit(f"studio serve printed no page address: see {out / 'serve.log'}")
        page.goto(page_url)
        page.wait_for_function(
            "window.__studio && window.__studio.connected && Object.keys(window.__studio.controls.keys).length > 0", timeout=60_000
        )
        client = "browser:" + page.evaluate("window.__studio.tab")
        feed = StateFeed(api_port)
        started = time.monotonic()
        at_start = status(api_port) or {}
        print(
            f"page ready {time.time() - started_wall:.0f} s after the start, at step {feed.latest_step}; teaching {args.steps} steps",
            file=sys.stderr,
            flush=True,
        )

        def progress(t: HumanTeacher) -> None:
            now = status(api_port) or {}
            learner = now.get("learner") or {}
            print(
                f"taught {feed.latest_step - t.first_step}/{args.steps} steps (session step {feed.latest_step}, "
                f"{time.monotonic() - started:.0f} s): {t.presses} presses "
                f"({t.wrong_presses} wrong), a key held {100 * t.held_seconds / max(1e-9, time.monotonic() - started):.0f} % "
                f"of the time; world model {learner.get('wm_iterations')}, policy updates {learner.get('policy_updates')}, "
                f"backlog {learner.get('backlog_steps')}",
                file=sys.stderr,
                flush=True,
            )

        with open(out / "presses.jsonl", "w") as log:
            teacher = HumanTeacher(page, feed, args.env, args.method, options, log)
            teacher.run(args.steps, progress)
        taught_seconds = time.monotonic() - started
        before_stop = status(api_port) or {}
    finally:
        if feed is not None:
            feed.close()
        if context is not None:
            context.close()
        if playwright is not None:
            playwright.stop()
        stop_started = time.monotonic()
        if server.poll() is None:
            server.send_signal(signal.SIGTERM)
            try:
                server.wait(timeout=120)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait()
        shutdown_seconds = time.monotonic() - stop_started
    folder = sessions / first["session"]
    presses = [json.loads(line) for line in (out / "presses.jsonl").read_text().splitlines()]
    landings = press_landings(folder, client, presses)
    lags = sorted(1000 * x["lag_s"] for x in landings if x["lag_s"] is not None)
    recorded = read_columns(folder, ("step", "h", "source", "client", "teacher_action"))
    by_keys = recorded["client"] == client if len(recorded["client"]) else np.zeros(0, bool)
    corrected = int(by_keys.sum())
    steps_recorded = int(recorded["step"].max()) if len(recorded["step"]) else 0
    metadata = read_metadata(folder)
    events = read_events(folder)
    step_count = max(1, before_stop.get("step", args.steps))
    # the learner's time over the taught steps, from its own timers (as realtime_learning.py reports it),
    # and how much of its busy time it had a core for (CPU seconds / wall seconds)
    from realtime import LEARNER_PARTS, difference, dig

    spent = {
        part: difference(dig(before_stop, "learner", "seconds", part), dig(at_start, "learner", "seconds", part)) or 0.0
        for part in LEARNER_PARTS
    }
    cpu = {
        part: difference(dig(before_stop, "learner", "cpu_seconds", part), dig(at_start, "learner", "cpu_seconds", part)) or 0.0
        for part in LEARNER_PARTS
        if part != "idle"
    }
    total, busy = sum(spent.values()), sum(v for k, v in spent.items() if k != "idle")
    learner_split = {part: seconds / total for part, seconds in spent.items()} if total > 0 else None
    summary = {
        "env": args.env,
        "method": args.method,
        "arch": "full",
        "seeds": [args.seed],
        "steps": step_count,
        "teacher": "human_like",
        "options": {**asdict(options), "eval_episodes": args.eval_episodes, "server_args": args.server_arg},
        "first_taught_step": teacher.first_step,
        "taught_steps": max(0, before_stop.get("step", 0) - teacher.first_step),
        "presses": teacher.presses,
        "wrong_presses": teacher.wrong_presses,
        "undos": len(teacher.undo_times),
        "undos_recorded": sum(1 for e in events if e.get("type") == "undo"),
        "steps_withdrawn": len(withdrawn_steps(events)),
        "decisions": teacher.decisions,
        "attentive_decisions": teacher.attentive,
        "held_seconds": teacher.held_seconds,
        "press_events_recorded": sum(1 for _ in landings),
        "presses_that_corrected": sum(1 for x in landings if x["steps"] > 0),
        "corrected_steps_recorded": corrected,
        "press_lag_ms": {"min": lags[0], "median": lags[len(lags) // 2], "max": lags[-1]} if lags else None,
        "taught_wm_updates_per_step": (
            difference(dig(before_stop, "learner", "wm_iterations"), dig(at_start, "learner", "wm_iterations")) or 0
        )
        / max(1, before_stop.get("step", 0) - teacher.first_step),
        "taught_policy_updates_per_step": (
            difference(dig(before_stop, "learner", "policy_updates"), dig(at_start, "learner", "policy_updates")) or 0
        )
        / max(1, before_stop.get("step", 0) - teacher.first_step),
        "learner_split": learner_split,
        "learner_cpu_share": sum(cpu.values()) / busy if busy > 0 else None,
        "taught_seconds": taught_seconds,
        "shutdown_seconds": shutdown_seconds,
        "steps_recorded": steps_recorded,
        "steps_at_stop": before_stop.get("step"),
        "session_status": metadata.get("status"),
        "session": str(folder),
        "browser_client": client,
        "date": datetime.fromtimestamp(started_wall, UTC).isoformat(timespec="seconds"),
        "git_commit": git_commit(),
        "machine": lscpu_model(),
        "command": "python benchmarks/human_like.py " + " ".join(sys.argv[1:]),
    }
    text = (
        f"{step_count} real-time steps, {summary['taught_steps']} of them taught ({taught_seconds:.0f} s), human-like teacher (reaction {options.reaction_ms:.0f} ms, "
        f"{options.decide_hz:g} decisions/s, holds >= {options.hold_ms:.0f} ms, error {options.error_prob:g}): "
        f"{teacher.presses} presses ({teacher.wrong_presses} wrong, {len(teacher.undo_times)} undone), {corrected} corrected steps recorded"
        + (f", judged state -> corrected step median {summary['press_lag_ms']['median']:.0f} ms" if lags else "")
    )
    if not args.no_eval:
        evaluation = evaluate_checkpoint(folder, args.env, args.method, args.eval_episodes)
        summary.update(evaluation_fields(evaluation, step_count))
        text += (
            f"; normalised {evaluation['normalized']:.3f} (returns {', '.join(f'{r:.0f}' for r in evaluation['returns'])}), "
            f"world model {summary['wm_updates_per_step']:.3f} it/step, policy {summary['policy_updates_per_step']:.2f} updates/step"
        )
    if learner_split:
        text += (
            "; learner time world model/policy/publish/idle "
            + "/".join(f"{100 * learner_split[part]:.0f}" for part in learner_split)
            + f" %, on a core {100 * summary['learner_cpu_share']:.0f} % of its busy time"
        )
    text += f"; {steps_recorded} steps recorded, status {metadata.get('status')}"
    summary["text"] = text
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(text, flush=True)


if __name__ == "__main__":
    main()
