"""What a key or an on-screen button means, per env and learning rule.

Two controls per action dimension. For D-COACH a control gives h (push the action this way);
for HG-DAgger it is a teleoperation command, the action executed and imitated while it is held
(normalised units: -1 and +1 are the env's action bounds).

    dimension 0: ArrowLeft / ArrowRight     dimension 1: ArrowDown / ArrowUp
    dimension 2: KeyS / KeyW                 (Car Racing: the reference's four-arrow mapping)
"""

from __future__ import annotations

import dataclasses

import numpy as np

KEYS_PER_DIMENSION = (("ArrowLeft", "ArrowRight"), ("ArrowDown", "ArrowUp"), ("KeyS", "KeyW"))
KEY_SYMBOLS = {"ArrowLeft": "\u2190", "ArrowRight": "\u2192", "ArrowDown": "\u2193", "ArrowUp": "\u2191",
               "KeyS": "S", "KeyW": "W"}

# per env: (name of each action dimension, (label for -, label for +) per dimension)
ACTION_NAMES = {
    "pendulum": (("torque",), (("torque left", "torque right"),)),
    "mountaincar": (("push",), (("push left", "push right"),)),
    "conveyor": (("across", "height"), (("move left", "move right"), ("lower", "lift"))),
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
        return {"action": self.action} if method == "hg_dagger" else {"h": self.h}


def controls(env: str, action_dim: int) -> list[Control]:
    """The controls of ``env`` (at most three action dimensions get keys)."""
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


def _plain(label: str) -> str:
    return label.split(" (")[0].strip(" \u25c0\u25b6\u25b2\u25bc")


def help_text(method: str, env: str, action_dim: int) -> str:
    """What the keys do, for a newcomer (Markdown)."""
    keys = ", ".join(f"**{KEY_SYMBOLS.get(c.key, c.key)}** {_plain(c.label)}" for c in controls(env, action_dim))
    if method == "hg_dagger":
        return ("**HG-DAgger: take over and drive.** While you hold a key (or a button), your command is "
                f"executed instead of the agent's, and the agent learns to imitate it after each episode. Keys: {keys}. "
                "Let go to hand control back.")
    return ("**D-COACH: push the action this way.** While you hold a key (or a button), the agent's action "
            f"is nudged in that direction on every step, and it learns from it at once. Keys: {keys}. "
            "Say *which way*, not how much; let go when it behaves.")
