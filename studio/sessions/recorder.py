"""The recorder: owns one session folder and writes it while the session runs, from its own thread.

The folder's files are listed in ``studio.sessions.folder``. Everything is append-only, so a crash
loses at most the last second of steps.
"""

from __future__ import annotations

import csv
import datetime
import json
import os
import queue
import re
import secrets
import subprocess
import threading
import time
import zipfile
from pathlib import Path

import numpy as np

from studio.core.errors import StudioError
from studio.core.threads import lower_thread_priority
from studio.sessions.folder import EPISODES, EVENTS, SESSION_JSON, STEPS, TERMINAL, count_steps, process_identity, step_chunks

FLUSH_SECONDS = 1.0
RECORDER_NICE = 5  # compression must not delay the control loop
EPISODE_FIELDS = ("episode", "eval", "return", "length", "feedback_steps", "first_step", "duration_s", "wall_end")


def new_session_id(env: str, method: str) -> str:
    """A new session's folder name: when, what and a random tail, in the characters a session id may
    hold (``catalog.SESSION_ID``): a plug-in env's ``module:EnvName-v0`` becomes ``module_EnvName-v0``."""
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    what = re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{env}-{method}")[:96]
    return f"{stamp}-{what}-{secrets.token_hex(2)}"


def _git_sha() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def write_json_atomic(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=_jsonable))
    os.replace(tmp, path)


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _drop_partial_line(path: Path) -> None:
    """Truncate ``path`` after its last newline (nothing if it ends with one or does not exist)."""
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with open(path, "r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)


class Recorder:
    """Writes a session folder from a background thread; ``step``/``episode``/``event`` never block.

    Args:
        folder: the session folder (created; with ``resume``, an existing one that is appended to).
        metadata: what session.json holds besides status and times (with ``resume``: the folder's
            own session.json, which gains a ``resumed`` entry).
        resume: continue an existing folder: new chunks after the last, rows and events appended.
    """

    def __init__(self, folder: Path, metadata: dict, *, resume: bool = False) -> None:
        self.folder = Path(folder)
        self.steps_written = 0
        self._chunk = 0
        if resume:
            self._chunk = max((int(p.stem) for p in step_chunks(self.folder) if p.stem.isdigit()), default=0)
            resumed = list(metadata.get("resumed", [])) + [{"at": time.time(), "previous_status": metadata.get("status")}]
            self.metadata = dict(metadata, status="running", resumed=resumed, **process_identity())
            self.metadata.pop("ended", None)
            self.steps_written = count_steps(self.folder)
            for name in (EPISODES, EVENTS):
                _drop_partial_line(self.folder / name)  # a crash may have cut the last line short
        else:
            (self.folder / STEPS).mkdir(parents=True, exist_ok=False)
            self.metadata = dict(metadata, started=time.time(), status="running", git_sha=_git_sha(), **process_identity())
        write_json_atomic(self.folder / SESSION_JSON, self.metadata)
        self._queue: queue.Queue = queue.Queue()
        self._rows: list[dict] = []
        self.error: str | None = None
        episodes = self.folder / EPISODES
        fresh = not (resume and episodes.exists() and episodes.stat().st_size > 0)
        self._episodes = open(episodes, "w" if fresh else "a", newline="")
        self._episode_writer = csv.DictWriter(self._episodes, fieldnames=EPISODE_FIELDS)
        if fresh:
            self._episode_writer.writeheader()
        self._episodes.flush()
        self._events = open(self.folder / EVENTS, "a")
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    # -- called from any thread ------------------------------------------------------------
    def step(self, record: dict) -> None:
        self._queue.put(("step", record))

    def episode(self, row: dict) -> None:
        self._queue.put(("episode", row))

    def event(self, event: dict) -> None:
        self._queue.put(("event", event))

    def update_metadata(self, fields: dict) -> None:
        """Merge ``fields`` into session.json (rewritten atomically), e.g. a stage that began."""
        self._queue.put(("metadata", dict(fields)))

    def terminal(self, episode: int, obs: np.ndarray, *, terminated: bool, truncated: bool) -> None:
        """The observation an episode ended on, and how it ended."""
        self._queue.put(("terminal", (episode, np.asarray(obs), bool(terminated), bool(truncated))))

    def close(self, status: str = "complete") -> None:
        self._queue.put(("close", status))
        self._thread.join(timeout=30)

    # -- the recorder thread -------------------------------------------------------------
    def _run(self) -> None:
        lower_thread_priority(RECORDER_NICE)  # compression must not delay the control loop
        last_flush = time.monotonic()
        while True:
            try:
                kind, payload = self._queue.get(timeout=FLUSH_SECONDS / 4)
            except queue.Empty:
                kind, payload = None, None
            try:
                if kind == "step":
                    self._rows.append(payload)
                elif kind == "episode":
                    self._episode_writer.writerow({k: payload.get(k) for k in EPISODE_FIELDS})
                    self._episodes.flush()
                elif kind == "event":
                    self._events.write(json.dumps(payload, default=_jsonable) + "\n")
                    self._events.flush()
                elif kind == "terminal":
                    self._write_terminal(*payload)
                elif kind == "metadata":
                    self.metadata.update(payload)
                    write_json_atomic(self.folder / SESSION_JSON, self.metadata)
                elif kind == "close":
                    self._flush_steps()
                    self._episodes.close()
                    self._events.close()
                    self.metadata.update(status=payload, ended=time.time(), steps=self.steps_written)
                    write_json_atomic(self.folder / SESSION_JSON, self.metadata)
                    return
                if time.monotonic() - last_flush >= FLUSH_SECONDS:
                    self._flush_steps()
                    last_flush = time.monotonic()
            except Exception as exc:  # a full disk must not stop the session; say so in the UI
                self.error = f"recording failed: {type(exc).__name__}: {exc}"

    def _write_terminal(self, episode: int, obs: np.ndarray, terminated: bool, truncated: bool) -> None:
        folder = self.folder / TERMINAL
        folder.mkdir(exist_ok=True)
        path = folder / f"{episode:06d}.npz"
        tmp = path.with_name(path.stem + ".tmp.npz")
        np.savez_compressed(tmp, obs=obs, terminated=terminated, truncated=truncated)
        os.replace(tmp, path)

    def _flush_steps(self) -> None:
        if not self._rows:
            return
        rows, self._rows = self._rows, []
        arrays = {key: np.stack([np.asarray(row[key]) for row in rows]) for key in rows[0]}
        self._chunk += 1
        path = self.folder / STEPS / f"{self._chunk:06d}.npz"
        tmp = path.with_name(path.stem + ".tmp.npz")
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, path)
        self.steps_written += len(rows)


def read_steps(folder: Path) -> dict[str, np.ndarray]:
    """All recorded steps of a session folder, concatenated (closed chunks only)."""
    loaded = []
    for chunk in step_chunks(folder):
        try:
            with np.load(chunk) as data:
                loaded.append(dict(data))
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise StudioError(f"{chunk} cannot be read ({type(exc).__name__}: {exc}); the session's other files are intact") from None
    if not loaded:
        return {}
    return {key: np.concatenate([c[key] for c in loaded]) for key in loaded[0]}
