"""Simulated teachers (PAPER.md section 5), one per learning rule, from one oracle.

Each step the teacher computes the oracle's action (normalised to [-1, 1]) and compares it with
the agent's. A reaction delay makes its answer at step t judge what it saw at step t - delay.

    dcoach     with probability P(t) = alpha * exp(-lambda * t): h_i = sign(a_teacher,i - a_agent,i)
               where the gap exceeds the dead band theta; each sign flips with probability error_prob
    hg_dagger  with probability P(t), where some |a_teacher,i - a_agent,i| > takeover_threshold:
               takes over, i.e. gives its action (executed and aggregated)
    dagger     gives its action every step (a label; the learner decides what is executed)
"""

from __future__ import annotations

import collections
import math
from typing import NamedTuple

import numpy as np

from studio.config import TeacherConfig
from studio.envs import ImageObservation
from studio.teachers.oracles import Oracle


class Correction(NamedTuple):
    """A teacher's answer for one step: h (A,) in {-1, 0, 1} and/or an action (A,) in [-1, 1]."""

    h: np.ndarray
    action: np.ndarray | None = None


class SimulatedTeacher:
    """Corrections from an oracle.

    Args:
        oracle: ``function(env) -> action`` in env units.
        config: alpha, lambda, dead band, error probability, delay, takeover threshold.
        rng: every random draw of the teacher.
        method: which learning rule the answers are for (dcoach, hg_dagger, dagger).
    """

    def __init__(self, *, oracle: Oracle, config: TeacherConfig, rng: np.random.Generator, method: str = "dcoach") -> None:
        self.oracle = oracle
        self.config = config
        self.rng = rng
        self.method = method
        self._seen: collections.deque = collections.deque()

    def reset(self) -> None:
        """A new episode: what the teacher saw before is no longer relevant."""
        self._seen.clear()

    def probability(self, step: int) -> float:
        return self.config.alpha * math.exp(-self.config.decay * step)

    def teacher_action(self, env: ImageObservation) -> np.ndarray:
        """The oracle's action, normalised to [-1, 1]."""
        return env.normalize_action(self.oracle(env.env))

    def correct(self, env: ImageObservation, agent_action: np.ndarray, step: int) -> Correction:
        """This step's answer for the teacher's learning rule."""
        agent_action = np.asarray(agent_action, dtype=np.float32)
        silent = Correction(np.zeros(len(agent_action), dtype=np.float32))
        self._seen.append((self.teacher_action(env), agent_action))
        draws = self.rng.random(1 + len(agent_action))  # drawn every step: the stream never depends on branches
        if len(self._seen) <= self.config.delay:
            return silent
        teacher, agent = self._seen.popleft()
        if self.method == "dagger":
            return silent._replace(action=teacher)
        if draws[0] >= self.probability(step):
            return silent
        gap = teacher - agent
        if self.method == "hg_dagger":
            return silent._replace(action=teacher) if np.any(np.abs(gap) > self.config.takeover_threshold) else silent
        h = np.where(np.abs(gap) > self.config.deadband, np.sign(gap), 0.0)
        flip = draws[1:] < self.config.error_prob
        return Correction(np.where(flip, -h, h).astype(np.float32))

    def feedback(self, env: ImageObservation, agent_action: np.ndarray, step: int) -> np.ndarray:
        """D-COACH's h in {-1, 0, 1}^A for this step (zeros when the teacher stays silent)."""
        return self.correct(env, agent_action, step).h
