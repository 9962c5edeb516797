"""The feedback channel: corrections from any thread, taken by the control loop once per step.

Browser keys and on-screen buttons *hold*: a press keeps giving the same feedback on every step
until its release, and the last control pressed wins while several are held. A press released
before the control loop took it (a tap shorter than a step) still counts once. A scripted teacher
answers the step a lockstep session waits on with ``answer`` (after the loop's ``expect``; the loop
waits for it with ``wait_answer``) or, in real time, the next step the loop takes with
``submit_next``. Every method is O(1) and never blocks on learning, so UI and network callbacks
can call it directly.

In the key press -> learner update flow it is the hand-over between the API's threads and the
session's loop: presses and answers in, ``take(step)`` out, once per step. What a correction carries
and means is decided in ``studio.runtime.keys`` (D-COACH's h in {-1, 0, 1}^A, or a teacher action
in [-1, 1]^A for HG-DAgger; ``keys.interpret``).
"""

from __future__ import annotations

import dataclasses
import itertools
import threading
import time

import numpy as np

ANSWER_WINDOW = 3  # real time: a scripted answer may be for any of the last 3 steps announced
PRESS_SOURCES = ("keyboard", "button")  # what a person in the page presses with (a key, or a button held with the mouse)


class AnswerRefused(ValueError):
    """A scripted teacher's answer the session cannot take; the message says why (nothing changed)."""


@dataclasses.dataclass(frozen=True)
class Feedback:
    """One correction as the control loop applied it.

    h: (A,) in {-1, 0, 1} or None; action: (A,) in [-1, 1] or None. source: keyboard, button or
    scripted; client: who sent it (a browser tab's id, a websocket client). t_client: the sender's
    event time (ms since the epoch, where it gave one); t_server: when the server received it
    (time.time(), seconds); step: the step it was applied to. erred: the sender says this answer is
    one of its simulated teacher's deliberate mistakes (``studio teach`` with --error-prob).
    """

    h: np.ndarray | None
    action: np.ndarray | None
    source: str
    client: str
    control: str
    t_client: float | None
    t_server: float
    step: int = -1
    erred: bool = False

    @property
    def silent(self) -> bool:
        """A teacher's "nothing this step": no action and no direction (h absent or all zero)."""
        return self.action is None and (self.h is None or not self.h.any())


@dataclasses.dataclass
class _Hold:
    feedback: Feedback
    order: int
    taken: bool = False
    released: bool = False


class FeedbackChannel:
    """Thread-safe holds and one-shot answers; ``take(step)`` gives the feedback for a step."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._holds: dict[tuple[str, str], _Hold] = {}
        self._answers: dict[int, Feedback] = {}
        self._next: Feedback | None = None
        self._open: int | None = None  # lockstep: the step that awaits its one answer
        self._answered = threading.Condition(self._lock)
        self._order = itertools.count()

    def press(
        self,
        *,
        client: str,
        control: str,
        source: str,
        h: np.ndarray | None = None,
        action: np.ndarray | None = None,
        t_client: float | None = None,
    ) -> None:
        """``control`` of ``client`` is down: its feedback applies every step until ``release``."""
        feedback = Feedback(_vector(h), _vector(action), source, client, control, t_client, time.time())
        with self._lock:
            held = self._holds.get((client, control))
            if held is not None and not held.released:
                return  # key auto-repeat: the hold is already running
            self._holds[(client, control)] = _Hold(feedback, next(self._order))

    def release(self, *, client: str, control: str) -> None:
        with self._lock:
            held = self._holds.get((client, control))
            if held is None:
                return
            if held.taken:
                del self._holds[(client, control)]
            else:
                held.released = True  # a tap: it still applies to the next step, once

    def release_client(self, client: str) -> None:
        """A tab closed or a connection dropped: everything it held is released."""
        with self._lock:
            for key in [k for k in self._holds if k[0] == client]:
                self._holds.pop(key)

    def release_all(self) -> None:
        with self._lock:
            self._holds.clear()
            self._answers.clear()
            self._next = None

    def submit_next(
        self,
        *,
        client: str,
        source: str,
        h: np.ndarray | None = None,
        action: np.ndarray | None = None,
        t_client: float | None = None,
        erred: bool = False,
    ) -> None:
        """A one-shot answer for the next step the loop takes (a real-time scripted teacher's)."""
        feedback = Feedback(_vector(h), _vector(action), source, client, "answer", t_client, time.time(), erred=erred)
        with self._lock:
            self._next = feedback

    def expect(self, step: int) -> None:
        """Lockstep: ``step`` now awaits an answer; ``answer`` accepts one, for it only."""
        with self._lock:
            self._open = step

    def answer(
        self,
        step: int,
        *,
        client: str,
        source: str,
        h: np.ndarray | None = None,
        action: np.ndarray | None = None,
        t_client: float | None = None,
        erred: bool = False,
    ) -> bool:
        """The answer to the expected step; False (and nothing stored) for any other step or a
        second answer. Checked and stored under one lock, so an answer is either applied or refused."""
        feedback = Feedback(_vector(h), _vector(action), source, client, "answer", t_client, time.time(), erred=erred)
        with self._lock:
            if step != self._open or step in self._answers:
                return False
            self._answers[step] = feedback
            self._answered.notify_all()
            return True

    def wait_answer(self, step: int, timeout: float) -> bool:
        """Block until ``step`` has an answer (True) or ``timeout`` seconds pass (False)."""
        deadline = time.monotonic() + timeout
        with self._lock:
            while step not in self._answers:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._answered.wait(left)
            return True

    def held(self) -> list[str]:
        with self._lock:
            return [f"{c}:{k}" for (c, k), hold in self._holds.items() if not hold.released]

    def take(self, step: int) -> Feedback | None:
        """The feedback for ``step``: its scripted answer, else the most recently pressed hold."""
        with self._lock:
            for old in [s for s in self._answers if s < step]:
                del self._answers[old]
            if self._open == step:
                self._open = None
            answer = self._answers.pop(step, None)
            if answer is None and self._next is not None:
                answer, self._next = self._next, None
            if answer is not None:
                return dataclasses.replace(answer, step=step)
            if not self._holds:
                return None
            key, hold = max(self._holds.items(), key=lambda item: item[1].order)
            hold.taken = True
            if hold.released:
                del self._holds[key]
            return dataclasses.replace(hold.feedback, step=step)


def _vector(value) -> np.ndarray | None:
    return None if value is None else np.asarray(value, dtype=np.float32).ravel().copy()
