"""The Learner interface every learning rule implements (D-COACH now; HG-DAgger, DAgger later).

A public ``update()`` does the bookkeeping and calls the rule's ``_update()`` (template method).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from studio.buffers import FeedbackBatch
from studio.model import Network


class PolicyStep(NamedTuple):
    """What a learner sees of one control step.

    frames (T+1, 64, 64) uint8, actions (T, A), valid (T,): the raw history, current frame last.
    agent_action (A,): the policy's action in [-1, 1]. feedback (A,): D-COACH's h in {-1, 0, 1}.
    step: total steps so far.
    """

    frames: np.ndarray
    actions: np.ndarray
    valid: np.ndarray
    agent_action: np.ndarray
    feedback: np.ndarray
    step: int


class Learner:
    """Shapes ``network.policy`` from teacher feedback."""

    def __init__(self, *, network: Network) -> None:
        self.network = network
        self.updates = 0
        self.feedback_steps = 0
        self.last_loss = float("nan")

    def update(self, step: PolicyStep) -> None:
        if np.any(step.feedback != 0):
            self.feedback_steps += 1
        self._update(step)

    def _update(self, step: PolicyStep) -> None:
        raise NotImplementedError

    def policy_states(self, batch: FeedbackBatch) -> torch.Tensor:
        """s_t recomputed from raw histories with the current world model.

        Gradients reach the world model only for DPL, whose encoder learns from the policy loss.
        """
        if self.network.policy_reaches_world_model:
            return self.network.policy_state(batch.frames, batch.actions, batch.valid)
        with torch.no_grad():
            return self.network.policy_state(batch.frames, batch.actions, batch.valid)
