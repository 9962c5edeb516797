"""DAgger (docs/method.md): the teacher labels every step.

Every step adds (history, a_teacher) to D. The executed action is the teacher's with probability
beta = exp(-beta_decay * t), else the agent's, so the agent gradually takes over the states it
visits itself. Training is HG-DAgger's: SGD (or Adam) on D after each episode. Only sensible with a
simulated teacher, which can answer every step.
"""

from __future__ import annotations

import math

import numpy as np

from studio.learners.hg_dagger import HGDAgger


class DAgger(HGDAgger):
    """HG-DAgger's dataset and training, with a label on every step and a decaying mixture.

    The mixture draws from its own generator, so the control loop may ask for the executed
    action while a learner thread samples mini-batches.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.mix_rng = np.random.default_rng(self.rng.integers(2**63))

    def beta(self, step: int) -> float:
        return math.exp(-self.config.beta_decay * step)

    def executed_action(self, agent_action: np.ndarray, teacher_action: np.ndarray | None, step: int) -> np.ndarray:
        draw = self.mix_rng.random()  # drawn every step: the stream never depends on branches
        if teacher_action is None or draw >= self.beta(step):
            return agent_action
        return np.asarray(teacher_action, dtype=np.float32)
