"""The simulated D-COACH teacher (PAPER.md section 5).

Each step, with probability P(t) = alpha * exp(-lambda * t) (t in total steps), the teacher
compares the oracle's action with the agent's and gives h_i = sign(a_teacher,i - a_agent,i)
where the gap exceeds the dead band theta; each sign flips with probability error_prob. A
reaction delay makes the feedback at step t judge what the teacher saw at step t - delay.
"""

from __future__ import annotations

import collections
import math

import numpy as np

from studio.config import TeacherConfig
from studio.envs import ImageObservation
from studio.teachers.oracles import Oracle


class SimulatedTeacher:
    """Corrective feedback from an oracle.

    Args:
        oracle: ``function(env) -> action`` in env units.
        config: alpha, lambda, dead band, error probability, delay.
        rng: every random draw of the teacher.
    """

    def __init__(self, *, oracle: Oracle, config: TeacherConfig, rng: np.random.Generator) -> None:
        self.oracle = oracle
        self.config = config
        self.rng = rng
        self._seen: collections.deque = collections.deque()

    def reset(self) -> None:
        """A new episode: what the teacher saw before is no longer relevant."""
        self._seen.clear()

    def probability(self, step: int) -> float:
        return self.config.alpha * math.exp(-self.config.decay * step)

    def teacher_action(self, env: ImageObservation) -> np.ndarray:
        """The oracle's action, normalised to [-1, 1]."""
        return env.normalize_action(self.oracle(env.env))

    def feedback(self, env: ImageObservation, agent_action: np.ndarray, step: int) -> np.ndarray:
        """h in {-1, 0, 1}^A for this step (zeros when the teacher stays silent)."""
        self._seen.append((self.teacher_action(env), np.asarray(agent_action, dtype=np.float32)))
        draws = self.rng.random(1 + len(agent_action))  # drawn every step: the stream never depends on branches
        if len(self._seen) <= self.config.delay:
            return np.zeros(len(agent_action), dtype=np.float32)
        teacher, agent = self._seen.popleft()
        if draws[0] >= self.probability(step):
            return np.zeros(len(agent_action), dtype=np.float32)
        gap = teacher - agent
        h = np.where(np.abs(gap) > self.config.deadband, np.sign(gap), 0.0)
        flip = draws[1:] < self.config.error_prob
        return np.where(flip, -h, h).astype(np.float32)
