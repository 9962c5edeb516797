"""What a key, an on-screen button or a teacher's answer means, per env and learning rule: the one
place that decides it.

Two controls per action dimension. For D-COACH a control gives h (push the action this way);
for HG-DAgger (and DAgger) it is a teleoperation command, the action executed and imitated while
it is held (normalised units: -1 and +1 are the env's action bounds).

    dimension 0: ArrowLeft / ArrowRight     dimension 1: ArrowDown / ArrowUp
    dimension 2: KeyS / KeyW                 (Car Racing: the reference's four-arrow mapping)

Its place in the key press -> learner update flow: a session's ``controls`` (``Controls``, built
here from its task and method) tell the API what a pressed key puts into the FeedbackChannel and
tell the page (through the API) which keys and buttons there are; at each step the control loop
turns what it took from the channel into the learning rule's ``Correction`` with ``interpret``.
What the rule then does with it (HG-DAgger executes the teacher's action) is the rule's business
(``studio.learners``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from studio.core.config import task_of
from studio.core.methods import method as method_of
from studio.envs.lunarlander import TASKS as LUNARLANDER_TASKS
from studio.envs.pusht import TASKS as PUSHT_TASKS
from studio.learners.base import Correction
from studio.runtime.feedback import Feedback

KEYS_PER_DIMENSION = (("ArrowLeft", "ArrowRight"), ("ArrowDown", "ArrowUp"), ("KeyS", "KeyW"))
KEY_SYMBOLS = {"ArrowLeft": "\u2190", "ArrowRight": "\u2192", "ArrowDown": "\u2193", "ArrowUp": "\u2191", "KeyS": "S", "KeyW": "W"}

# per env: (name of each action dimension, (label for -, label for +) per dimension)
ACTION_NAMES = {
    "pendulum": (("torque",), (("torque left", "torque right"),)),
    "mountaincar": (("push",), (("push left", "push right"),)),
    "conveyor": (("across", "height"), (("move left", "move right"), ("lower", "lift"))),
    # the lander's dims are (side engines, main engine), so the side engines get the left and right
    # arrows and the main engine the up and down ones (studio.envs.lunarlander)
    **dict.fromkeys(LUNARLANDER_TASKS, (("side engines", "main engine"), (("tilt left", "tilt right"), ("less thrust", "more thrust")))),
    # Push-T's dims are (right, up) on the screen (studio.envs.pusht)
    **dict.fromkeys(PUSHT_TASKS, (("across", "up-down"), (("move left", "move right"), ("move down", "move up")))),
}

# Car Racing (steer, gas, brake), docs/method.md: up = (0, +1, -1), down = (0, -1, +1),
# right = (+1, -1, 0), left = (-1, -1, 0) as D-COACH signs; as teleoperation (normalised, -1 is
# no gas / no brake): up = full gas, down = full brake, left/right = full steer, coasting.
CARRACING = (
    ("ArrowLeft", "\u25c0 steer left", (-1, -1, 0), (-1, -1, -1)),
    ("ArrowRight", "steer right \u25b6", (1, -1, 0), (1, -1, -1)),
    ("ArrowUp", "\u25b2 gas", (0, 1, -1), (0, 1, -1)),
    ("ArrowDown", "\u25bc brake", (0, -1, 1), (0, -1, 1)),
)


@dataclasses.dataclass(frozen=True)
class Control:
    """One key / button: its key code, its button label, D-COACH's h and HG-DAgger's action."""

    key: str
    label: str
    h: np.ndarray
    action: np.ndarray

    def feedback(self, method: str) -> dict:
        """The FeedbackChannel arguments this control gives under ``method``."""
        return {"action": self.action} if reads_action(method) else {"h": self.h}

    @property
    def plain_label(self) -> str:
        """The button's label without its arrow and key, e.g. 'move left'."""
        return self.label.split(" (")[0].strip(" \u25c0\u25b6\u25b2\u25bc")

    @property
    def key_label(self) -> str:
        """The key and what it does, e.g. '\u2190 move left'."""
        return f"{KEY_SYMBOLS.get(self.key, self.key)} {self.plain_label}"


def reads_action(method: str) -> bool:
    """Whether ``method`` takes the teacher's action (HG-DAgger, DAgger); D-COACH takes h."""
    return method_of(method).reads_action


def controls(env: str, action_dim: int) -> list[Control]:
    """The controls of ``env`` (at most three action dimensions get keys)."""
    env = task_of(env)
    if env == "carracing" and action_dim == 3:
        return [Control(k, label, np.array(h, np.float32), np.array(a, np.float32)) for k, label, h, a in CARRACING]
    names = ACTION_NAMES.get(env)
    result = []
    for dim in range(min(action_dim, len(KEYS_PER_DIMENSION))):
        labels = names[1][dim] if names else (f"action {dim} down", f"action {dim} up")
        for sign, key, label in zip((-1, 1), KEYS_PER_DIMENSION[dim], labels):
            h = np.zeros(action_dim, np.float32)
            h[dim] = sign
            down, up = ("\u25bc", "\u25b2") if key in ("ArrowDown", "ArrowUp") else ("\u25c0", "\u25b6")
            arrow = f"{down} " if sign < 0 else ""
            tail = f" {up}" if sign > 0 else ""
            result.append(Control(key, f"{arrow}{label}{tail} ({KEY_SYMBOLS[key]})", h, h.copy()))
    return result


def help_text(method: str, env: str, action_dim: int) -> str:
    """What the keys do, for a newcomer (Markdown)."""
    keys = ", ".join(f"**{KEY_SYMBOLS.get(c.key, c.key)}** {c.plain_label}" for c in controls(env, action_dim))
    rule = method_of(method)
    return rule.help.format(title=rule.title, keys=keys)


class Controls:
    """A session's keys and buttons: its env's controls under its method (``session.controls``).

    Args:
        env, method, action_dim: the session's task and learning rule.
    """

    def __init__(self, env: str, method: str, action_dim: int) -> None:
        self.env, self.method, self.action_dim = env, method, action_dim
        self.all: tuple[Control, ...] = tuple(controls(env, action_dim))
        self.by_key: dict[str, Control] = {c.key: c for c in self.all}  # key code -> Control

    @property
    def help(self) -> str:
        """What the keys do, for a newcomer (Markdown)."""
        return help_text(self.method, self.env, self.action_dim)

    def for_page(self) -> dict:
        """key code -> button label and button label -> key code, and the method: the ``controls``
        message the page script (web_assets/studio.js) gets over /ws/browser."""
        return {"keys": {c.key: c.label for c in self.all}, "buttons": {c.label: c.key for c in self.all}, "method": self.method}


def interpret(feedback: Feedback | None, *, method: str, action_dim: int) -> Correction:
    """What the control loop took from the FeedbackChannel (a ``Feedback`` or None), as the learning
    rule's Correction: D-COACH reads h (its signs), HG-DAgger and DAgger an action (clipped to
    [-1, 1]); anything else, or the wrong size, is no correction. ``erred`` is carried over."""
    silent = Correction(np.zeros(action_dim, np.float32))
    if feedback is None:
        return silent
    if reads_action(method):
        if feedback.action is None or feedback.action.shape != (action_dim,):
            return silent
        return silent._replace(action=np.clip(feedback.action, -1, 1).astype(np.float32), erred=feedback.erred)
    if feedback.h is None or feedback.h.shape != (action_dim,):
        return silent
    return Correction(np.clip(np.sign(feedback.h), -1, 1).astype(np.float32), erred=feedback.erred)
