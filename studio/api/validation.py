"""Every message a client sends, parsed and checked in one place (the protocol is
``studio.api.protocol.DESCRIPTION``).

Each check returns the message as a typed value or raises ``BadMessage``, whose text is the error
reply the client gets. Nothing here touches a session: a bad message changes nothing, and client
input never raises anything but ``BadMessage`` (so no traceback is ever logged for it).
"""

from __future__ import annotations

import json
import math
from collections.abc import Collection
from typing import NamedTuple

import numpy as np

from studio.api.protocol import CLIENT_ID, MAX_BROWSER_MESSAGE, MAX_TEACHER_MESSAGE
from studio.core.methods import method as method_of
from studio.runtime.feedback import PRESS_SOURCES

TEACHER_KINDS = ("feedback", "action", "none")
BROWSER_KINDS = ("press", "release", "undo")
SOURCES = PRESS_SOURCES


class BadMessage(ValueError):
    """A client message the API cannot use; ``str(exc)`` says what to send instead."""


class TooLong(BadMessage):
    """A message or body over its limit (HTTP 413)."""


class TeacherAnswer(NamedTuple):
    """A teacher's well-formed answer to a step (whether the step may be answered is the session's
    to say)."""

    kind: str  # one of TEACHER_KINDS
    step: int
    h: np.ndarray | None  # (action_dim,) float32 in {-1, 0, 1}, for "feedback"
    action: np.ndarray | None  # (action_dim,) float32 in [-1, 1], for "action"
    t_client: float | None  # ms since the epoch
    erred: bool  # one of a simulated teacher's deliberate mistakes


class BrowserMessage(NamedTuple):
    """A press or release of one of the session's controls, or an undo (``control`` empty)."""

    kind: str  # "press" or "release"
    control: str  # a key code of the session's key map
    source: str  # "keyboard" or "button"
    t_client: float | None  # the browser's event time, ms since the epoch


def frame_text(frame: dict) -> str:
    """The text of an ASGI ``websocket.receive`` frame; a binary frame is refused."""
    text = frame.get("text")
    if text is None:
        raise BadMessage("send text frames of JSON, not binary")
    return text


def json_object(raw: str | bytes, limit: int, *, what: str = "message") -> dict:
    """``raw`` parsed as a JSON object of at most ``limit`` characters (bytes for an HTTP body;
    ``what``: "body" then). NaN and Infinity are refused: every number a client sends is finite."""
    if len(raw) > limit:
        unit = "bytes" if isinstance(raw, bytes) else "characters"
        raise TooLong(f"{what} too long ({len(raw)} > {limit} {unit})")
    try:
        message = json.loads(raw, parse_constant=_reject_constant)
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError
        raise BadMessage(f"not JSON: {exc}") from None
    if not isinstance(message, dict):
        raise BadMessage(f"the {what} must be a JSON object")
    return message


def client_name(client: str, *, obs: str = "") -> None:
    """The websockets' query parameters: ``client`` (and the teacher's ``obs``)."""
    if not CLIENT_ID.match(client):
        raise BadMessage("the client query parameter must be 1-64 of A-Z a-z 0-9 _ . : -")
    if obs not in ("", "png"):
        raise BadMessage("the obs query parameter must be empty or 'png'")


def teacher_answer(text: str, *, method: str, action_dim: int) -> TeacherAnswer:
    """One teacher frame's text, checked against the session's method and action size."""
    message = json_object(text, MAX_TEACHER_MESSAGE)
    kind = message.get("type")
    if not isinstance(kind, str) or kind not in TEACHER_KINDS:
        raise BadMessage(f"type must be one of {', '.join(TEACHER_KINDS)}")
    step = message.get("step")
    if not isinstance(step, int) or isinstance(step, bool):
        raise BadMessage("step must be an integer (the step being answered)")
    wanted = method_of(method).answer
    if kind not in (wanted, "none"):
        raise BadMessage(f"this session's method is {method}: answer with type {wanted!r} (or 'none')")
    t_client = _client_time(message)
    erred = message.get("erred", False)
    if not isinstance(erred, bool):
        raise BadMessage("erred must be true, false or absent (whether the answer is a simulated teacher's mistake)")
    h = _vector(message, "h", action_dim, "sign") if kind == "feedback" else None
    action = _vector(message, "action", action_dim, "unit") if kind == "action" else None
    return TeacherAnswer(kind=kind, step=step, h=h, action=action, t_client=t_client, erred=erred)


def browser_message(text: str, *, controls: Collection[str]) -> BrowserMessage:
    """One browser frame's text; ``controls``: the key codes of the session's key map."""
    message = json_object(text, MAX_BROWSER_MESSAGE)
    kind, control = message.get("type"), message.get("control")
    if not isinstance(kind, str) or kind not in BROWSER_KINDS:
        raise BadMessage("type must be 'press', 'release' or 'undo'")
    if kind == "undo":  # take back the last seconds' corrections: no control
        control = ""
    elif not isinstance(control, str) or control not in controls:
        raise BadMessage(f"unknown control {control!r}: this session has {', '.join(controls) or 'none (none is running now)'}")
    t_client = _client_time(message)
    source = message.get("source", "keyboard")
    if not isinstance(source, str) or source not in SOURCES:
        raise BadMessage("source must be 'keyboard' or 'button'")
    return BrowserMessage(kind=kind, control=control, source=source, t_client=t_client)


def study_answer(body: dict) -> tuple[str, object]:
    """``POST /api/study/answer``: the phase answered and the answer (the runner checks the answer)."""
    if not isinstance(body.get("phase"), str):
        raise BadMessage('send {"phase": "<the current phase>", "answer": {...}}')
    return body["phase"], body.get("answer")


def study_pause(body: dict) -> bool:
    """``POST /api/study/pause``: whether to pause."""
    if not isinstance(body.get("paused"), bool):
        raise BadMessage('send {"paused": true} or {"paused": false}')
    return body["paused"]


def _reject_constant(name: str):
    raise ValueError(f"{name} is not allowed (JSON has finite numbers only)")


def _client_time(message: dict) -> float | None:
    t_client = message.get("t")
    if t_client is not None and not _finite(t_client):
        raise BadMessage("t must be a finite number (ms since the epoch) or absent")
    return t_client


def _finite(value) -> bool:
    """A JSON number (not a bool) that is finite as a float (an int past 1e308 is not)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _vector(message: dict, field: str, size: int, allowed: str) -> np.ndarray:
    """``message[field]`` as a float32 vector of ``size`` finite numbers: ``allowed`` is "sign"
    (-1, 0 or 1) or "unit" (in [-1, 1])."""
    value = message.get(field)
    if not isinstance(value, list) or len(value) != size:
        raise BadMessage(f"{field} must be a list of {size} number(s) (one per action dimension)")
    if not all(_finite(v) for v in value):
        raise BadMessage(f"{field} must hold finite numbers only")
    vector = np.asarray(value, dtype=np.float64)
    if allowed == "sign" and not np.all(np.isin(vector, (-1.0, 0.0, 1.0))):
        raise BadMessage(f"{field} values must be -1, 0 or 1")
    if allowed == "unit" and not np.all(np.abs(vector) <= 1.0):
        raise BadMessage(f"{field} values must lie in [-1, 1] (the normalised action space)")
    return vector.astype(np.float32)
