"""D-COACH (docs/method.md, Algorithm 2): learning from relative corrections.

On a step with feedback h: a_target = clip(a + h * e, -1, 1); one SGD update on that sample;
store (history, a_target); one update on a replay mini-batch. Every b steps: one more replay
mini-batch. Loss 0.5 * MSE(pi(s_t), a_target), s_t recomputed from the stored raw history.
"""

from __future__ import annotations

import numpy as np
import torch

from studio.buffers import FeedbackBuffer
from studio.config import DCoachConfig
from studio.learners.base import Learner, PolicyStep
from studio.model import Network


def corrected_action(action: np.ndarray, feedback: np.ndarray, error_magnitude: float) -> np.ndarray:
    """The D-COACH label: the action moved by e in the direction of h, kept in [-1, 1]."""
    return np.clip(np.asarray(action, dtype=np.float32) + np.asarray(feedback, dtype=np.float32) * error_magnitude, -1.0, 1.0)


class DCoach(Learner):
    """D-COACH on top of a (separately trained) world model.

    Args:
        network: the shared network; only ``network.policy_parameters()`` are trained here.
        config: e, SGD learning rate, buffer and replay schedule.
        history: tau, the raw history stored with each correction.
        rng: samples replay mini-batches.
    """

    def __init__(self, *, network: Network, config: DCoachConfig, history: int, rng: np.random.Generator,
                 feature_refresh: int = 0) -> None:
        super().__init__(network=network, feature_refresh=feature_refresh)
        self.config = config
        self.buffer = FeedbackBuffer(config.buffer_capacity, history, network.action_dim, rng=rng,
                                     feature_units=network.config.state_units)
        self.optimizer = self._make_optimizer(network.policy_parameters(self.trained_heads))

    def _make_optimizer(self, parameters: list) -> torch.optim.Optimizer:
        return torch.optim.SGD(parameters, lr=self.config.learning_rate)

    def _replay_batch(self) -> None:
        if len(self.buffer) >= self.config.replay_start:
            self._replay(self.config.replay_batch)

    def _update(self, step: PolicyStep) -> None:
        if np.any(step.feedback != 0):
            target = corrected_action(step.agent_action, step.feedback, self.config.error_magnitude)
            index = self.buffer.add(step.frames, step.actions, step.valid, target)
            self._fit(np.array([index]))  # the correction itself is never dropped
            self.on_correction_fitted()
            self._replay_batch()
        if step.step % self.config.replay_every == 0:
            self._replay_batch()
