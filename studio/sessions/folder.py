"""A session folder's layout: what the recorder writes there and every reader reads back.

    sessions/<id>/
      session.json    metadata and config (world_model_init: the world model it started from, or
                      null; with stages, stages: each begun stage with its start_step); status
                      running -> complete (atomic rewrite); host, pid and pid_started: the process
                      that writes it (``process_identity``)
      steps/NNNNNN.npz  the steps of about one second each (obs, actions, feedback, reward,
                      true state, predicted frame, times; with stages, the stage's name), written
                      to a temporary name (``*.tmp.npz``) and renamed
      episodes.csv    one row per episode, appended and flushed
      events.jsonl    key/button/client events with latency timestamps, appended and flushed
      terminal/NNNNNN.npz  each finished episode's last observation (after its last action) and
                      whether it terminated or was cut off (exports need both)
      checkpoints/gen-N/  the learner's whole state (``studio.model.files``)

Everything is append-only, so a crash loses at most the last second of steps. The recorder
(``studio.sessions.recorder``) writes the folder, the catalog (``studio.sessions.catalog``) reads it.
"""

from __future__ import annotations

import os
import socket
import zipfile
from pathlib import Path

import numpy as np

SESSION_JSON = "session.json"
STEPS = "steps"
EPISODES = "episodes.csv"
EVENTS = "events.jsonl"
TERMINAL = "terminal"
CHECKPOINTS = "checkpoints"


def step_chunks(folder: Path) -> list[Path]:
    """The closed chunks of steps, in order (a chunk still being written has a temporary name)."""
    return sorted(p for p in (Path(folder) / STEPS).glob("*.npz") if ".tmp" not in p.name)


def read_columns(folder: Path, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Only ``columns`` of every readable steps chunk, concatenated (cheap: no images); a damaged
    chunk is skipped."""
    parts: dict[str, list] = {c: [] for c in columns}
    for chunk in step_chunks(folder):
        try:
            with np.load(chunk) as data:
                values = {c: data[c] for c in columns}
        except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError):
            continue
        for c in columns:
            parts[c].append(values[c])
    return {c: np.concatenate(v) if v else np.zeros(0) for c, v in parts.items()}


def count_steps(folder: Path) -> int:
    """Steps on disk (closed chunks), from each chunk's step column; a damaged chunk counts 0."""
    return len(read_columns(folder, ("step",))["step"])


def process_identity() -> dict:
    """Who writes the folder: host, pid and the process's start time (so that a reader can tell
    a live session from one whose process died, even if the pid has been reused)."""
    return {"host": socket.gethostname(), "pid": os.getpid(), "pid_started": process_start_time(os.getpid())}


def process_start_time(pid: int) -> int | None:
    """The process's start time in clock ticks since boot (Linux /proc), or None where unknown."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return int(fields[19])  # field 22 of stat; the first two (pid, comm) are before the ')'
    except (OSError, IndexError, ValueError):
        return None
