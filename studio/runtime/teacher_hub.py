"""The scripted teachers connected to a session over ``/ws/teacher``, and what they are told.

The session announces every step (``step_message``; and every episode's start, and evaluations)
with ``announce``; each connected teacher has a ``deliver`` callback that must never block (the
API puts the message on the client's bounded queue from the event loop). A teacher that joins late
gets the current episode's and step's messages at once, so a lockstep session waiting for an
answer goes on when a teacher reconnects. The teacher's answer comes back the other way, through
the API into the session's FeedbackChannel: in the key press -> learner update flow it stands in
for the key press. (Not to be confused with ``studio.teachers``, the simulated teachers themselves.)
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np

Deliver = Callable[[dict], None]


class TeacherHub:
    """Thread-safe: the control loop announces, the API's websocket handlers join and leave."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._teachers: dict[str, Deliver] = {}
        self._episode: dict | None = None
        self._step: dict | None = None

    def join(self, client: str, deliver: Deliver) -> None:
        with self._lock:
            self._teachers[client] = deliver
            backlog = [m for m in (self._episode, self._step) if m is not None]
        for message in backlog:
            deliver(message)

    def leave(self, client: str) -> None:
        with self._lock:
            self._teachers.pop(client, None)

    def clients(self) -> list[str]:
        with self._lock:
            return sorted(self._teachers)

    def count(self) -> int:
        with self._lock:
            return len(self._teachers)

    @property
    def last_step(self) -> dict | None:
        return self._step

    def announce(self, message: dict) -> None:
        """Send ``message`` to every teacher; ``episode`` and ``step`` messages are kept for late joiners."""
        with self._lock:
            if message.get("type") == "episode":
                self._episode, self._step = message, None
            elif message.get("type") == "step":
                self._step = message
            targets = list(self._teachers.values())
        for deliver in targets:
            deliver(message)


def step_message(
    step: int,
    episode: int,
    episode_step: int,
    agent_action: np.ndarray,
    evaluating: bool,
    obs: np.ndarray,
    state: np.ndarray | None,
    taught: np.ndarray | None = None,
    stage_start: int = 0,
) -> dict:
    """A step's announcement to the scripted teachers (``/ws/teacher``). ``obs`` travels under a
    private key: the API encodes it as a PNG only for a client that asked for it. ``taught``: with
    stages, which dims the current stage teaches (a teacher corrects only those), and
    ``stage_start``, the step the stage began after (a simulated teacher's decay starts there)."""
    message = {
        "type": "step",
        "step": step,
        "episode": episode,
        "t": episode_step,
        "agent_action": [float(a) for a in agent_action],
        "evaluating": evaluating,
        "_obs": obs,
    }
    if state is not None:
        message["state"] = [float(v) for v in state]
    if taught is not None:
        message["taught"] = [bool(t) for t in taught]
        message["stage_start"] = int(stage_start)
    return message
