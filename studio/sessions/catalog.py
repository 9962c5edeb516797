"""Reading the sessions folder: which sessions exist, what each one is, and its files (read-only).

Everything a caller names (a session id, a file inside a session) is validated before it touches
the file system: an id is one folder name of safe characters, a file name is a relative path of
safe parts with no ``..``, and the resolved path must stay inside the session's folder. The folder's
layout, its step columns and their count are ``studio.sessions.folder``'s.
"""

from __future__ import annotations

import json
import os
import re
import socket
from pathlib import Path

from studio.core.errors import StudioError
from studio.sessions.folder import EPISODES, EVENTS, SESSION_JSON, count_steps, process_start_time

SESSION_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")
FILE_PART = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}$")
SUMMARY_FIELDS = ("id", "participant", "env", "method", "steps", "status", "started", "ended")


class SessionNotFound(StudioError):
    pass


def check_session_id(session_id: str) -> str:
    if not isinstance(session_id, str) or not SESSION_ID.match(session_id) or ".." in session_id:
        raise StudioError(f"bad session id {session_id!r}: 1-128 of A-Z a-z 0-9 _ . - (no '..'), starting with a letter or digit")
    return session_id


def session_folder(root: Path | str, session_id: str) -> Path:
    """The folder of an existing session (SessionNotFound if there is none)."""
    folder = Path(root) / check_session_id(session_id)
    if not (folder / SESSION_JSON).is_file():
        raise SessionNotFound(f"no session {session_id!r} in {root}")
    return folder


def read_metadata(folder: Path) -> dict:
    """session.json of a session folder; a clear StudioError when it is missing or corrupt."""
    path = Path(folder) / SESSION_JSON
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise SessionNotFound(f"{path} is missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StudioError(f"{path} cannot be read: {exc}") from None
    if not isinstance(data, dict):
        raise StudioError(f"{path} does not hold a JSON object")
    return data


def effective_status(metadata: dict) -> str:
    """The recorded status, except that a "running" session whose process has died (on this host)
    is "crashed": nothing closed it, so readers must take it as it is."""
    status = metadata.get("status")
    if status != "running":
        return str(status)
    pid = metadata.get("pid")
    if metadata.get("host") != socket.gethostname() or not isinstance(pid, int):
        return "running"  # another machine's session: it cannot be told from here
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return "crashed"
    except PermissionError:
        pass  # alive, someone else's
    started = metadata.get("pid_started")
    if started is not None and process_start_time(pid) != started:
        return "crashed"  # the pid now belongs to another process
    return "running"


def list_sessions(root: Path | str) -> list[dict]:
    """One summary per session folder under ``root``, oldest first; an unreadable session.json gives
    a row with status 'unreadable' and the reason, never an exception."""
    root = Path(root)
    if not root.is_dir():
        return []
    rows = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and SESSION_ID.match(p.name)):
        if not (folder / SESSION_JSON).exists():
            continue
        try:
            metadata = read_metadata(folder)
        except StudioError as exc:
            rows.append({"id": folder.name, "status": "unreadable", "error": str(exc)})
            continue
        row = {field: metadata.get(field) for field in SUMMARY_FIELDS}
        row["id"] = folder.name
        row["status"] = effective_status(metadata)
        if row["steps"] is None:  # not closed (running or crashed): count what is on disk
            row["steps"] = count_steps(folder)
        rows.append(row)
    return rows


def read_episode_rows(folder: Path) -> list[dict]:
    """episodes.csv with numbers parsed; a row cut short by a crash (or malformed) is skipped."""
    import csv

    path = Path(folder) / EPISODES
    if not path.exists():
        return []
    rows = []
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            try:
                rows.append(
                    {
                        "episode": int(row["episode"]),
                        "eval": int(row["eval"]),
                        "return": float(row["return"]),
                        "length": int(row["length"]),
                        "feedback_steps": int(row["feedback_steps"]),
                        "first_step": int(row["first_step"]),
                        "duration_s": float(row["duration_s"]),
                        "wall_end": float(row["wall_end"]),
                    }
                )
            except (KeyError, TypeError, ValueError):
                continue
    return rows


def read_events(folder: Path) -> list[dict]:
    """events.jsonl as a list; a line cut short by a crash (or otherwise not JSON) is skipped."""
    path = Path(folder) / EVENTS
    if not path.exists():
        return []
    events = []
    for line in path.read_text(errors="replace").splitlines():
        try:
            event = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(event, dict):
            events.append(event)
    return events


def withdrawn_steps(events: list[dict]) -> set[int]:
    """The steps an undo took back (its ``undo`` events' ranges): still recorded, no longer taught."""
    return {
        step
        for e in events
        if e.get("type") == "undo" and isinstance(e.get("from_step"), int) and isinstance(e.get("to_step"), int)
        for step in range(e["from_step"], e["to_step"] + 1)
    }


def list_files(folder: Path) -> list[str]:
    """The files of a session folder, as relative paths with '/'."""
    folder = Path(folder)
    return sorted(str(p.relative_to(folder)).replace("\\", "/") for p in folder.rglob("*") if p.is_file())


def session_file(root: Path | str, session_id: str, name: str) -> Path:
    """A file inside a session's folder, for download. Refuses absolute paths, '..', odd characters
    and anything (links included) that resolves outside the folder."""
    folder = session_folder(root, session_id)
    parts = name.split("/") if isinstance(name, str) else []
    if not parts or len(parts) > 4 or any(not FILE_PART.match(part) or ".." in part for part in parts):
        raise StudioError(f"bad file name {name!r}: a path inside the session folder, e.g. 'episodes.csv' or 'steps/000000.npz'")
    path = folder.joinpath(*parts)
    try:
        inside = path.resolve(strict=True).is_relative_to(folder.resolve(strict=True))
    except (OSError, RuntimeError):
        inside = False
    if not inside or not path.is_file():
        raise SessionNotFound(f"no file {name!r} in session {session_id!r}")
    return path
