"""The page's "it has learned" sign: a task solved, told apart from a task solved with help.

A newcomer cannot read a return curve, so the page says in words when the agent has done the task,
and whether it did it on its own (no correction while it did) or with the teacher's help. The rules
read the true state of each step, the same as the study report's success rules:

    pendulum     upright (|theta| < BALANCE_ANGLE) for BALANCE_SECONDS in a row
                 on its own: no correction during those seconds
    mountaincar  the car reaches the flag (position >= GOAL_POSITION)
                 on its own: no correction since the episode began

Other tasks have no rule, and the page shows no sign.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from studio.core.config import task_of

BALANCE_ANGLE = 0.3  # radians from upright (about 17 degrees)
BALANCE_SECONDS = 5.0
GOAL_POSITION = 0.45


class Milestone(NamedTuple):
    text: str  # e.g. "balanced the pendulum for 5 s"
    alone: bool  # no correction while it did
    episode: int
    step: int


class MilestoneTracker:
    """Fed every step; ``best`` is the latest milestone on its own, else the latest with help."""

    def __init__(self, env: str, hz: float) -> None:
        self.env = task_of(env)
        self.needed = max(1, int(round(BALANCE_SECONDS * hz)))
        self.best: Milestone | None = None
        self.count = 0  # milestones reached, alone or helped
        self._run, self._run_helped = 0, False  # pendulum: steps upright in a row, and whether helped
        self._episode, self._episode_helped, self._done_this_episode = -1, False, False

    def step(self, state: np.ndarray, helped: bool, episode: int, step: int) -> Milestone | None:
        """The milestone this step reaches, if any (at most one per episode)."""
        if episode != self._episode:
            self._episode, self._episode_helped, self._done_this_episode = episode, False, False
            self._run, self._run_helped = 0, False
        self._episode_helped |= helped
        reached = None
        if self.env == "pendulum":
            angle = abs((float(state[0]) + math.pi) % (2 * math.pi) - math.pi)
            if angle < BALANCE_ANGLE:
                self._run += 1
                self._run_helped |= helped
            else:
                self._run, self._run_helped = 0, False
            if self._run >= self.needed:
                reached = Milestone(f"balanced the pendulum for {BALANCE_SECONDS:g} s", not self._run_helped, episode, step)
        elif self.env == "mountaincar" and float(state[0]) >= GOAL_POSITION:
            reached = Milestone("reached the flag", not self._episode_helped, episode, step)
        if reached is None or self._done_this_episode:
            return None
        self._done_this_episode = True
        self.count += 1
        if reached.alone or self.best is None or not self.best.alone:
            self.best = reached
        return reached


def describe(milestone: Milestone | None) -> str:
    """The sign's words (Markdown), or "" before any milestone."""
    if milestone is None:
        return ""
    if milestone.alone:
        return f"\u2705 **Learned:** the agent {milestone.text} on its own (episode {milestone.episode}, step {milestone.step})."
    return (
        f"\u2714\ufe0f The agent {milestone.text} with your help (episode {milestone.episode}). "
        "Correct less and see whether it does it on its own."
    )
