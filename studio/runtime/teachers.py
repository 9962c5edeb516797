"""The scripted teachers connected to a session over ``/ws/teacher``, and what they are told.

The session announces every step (and every episode's start, and evaluations) with
``announce``; each connected teacher has a ``deliver`` callback that must never block (the API
puts the message on the client's bounded queue from the event loop). A teacher that joins late
gets the current episode's and step's messages at once, so a lockstep session waiting for an
answer goes on when a teacher reconnects.
"""

from __future__ import annotations

import threading
from typing import Callable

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
