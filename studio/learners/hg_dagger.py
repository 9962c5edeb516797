"""HG-DAgger (docs/method.md, Algorithm 1): learning from the teacher's interventions.

While the teacher intervenes its action is executed, and (history, a_teacher) is aggregated into
D; steps without an intervention teach nothing. The policy fits D on 0.5 * MSE by SGD (or Adam,
``ImitationConfig.optimizer``), in mini-batches after each episode (the reference) and, optionally,
a few per step. Labels are in
the policy's normalised action space, the same [-1, 1] as its tanh output.
"""

from __future__ import annotations

import numpy as np
import torch

from studio.core.config import ImitationConfig
from studio.learners.base import Learner, PolicyStep
from studio.learners.buffers import FeedbackBuffer
from studio.model import Network

LABEL_LIMIT = 0.95  # preactivation loss: a full-scale label becomes atanh(0.95) = 1.83, not infinity


class HGDAgger(Learner):
    """Aggregates the teacher's interventions and imitates them.

    Args:
        network: the shared network; only ``network.policy_parameters()`` are trained here.
        config: learning rate, dataset size, batch and training schedule.
        history: tau, the raw history stored with each sample.
        rng: samples mini-batches.
    """

    def __init__(
        self,
        *,
        network: Network,
        config: ImitationConfig,
        history: int,
        rng: np.random.Generator,
        feature_refresh: int = 0,
        rest_after: int = 0,
    ) -> None:
        super().__init__(network=network, feature_refresh=feature_refresh, rest_after=rest_after)
        self.config = config
        self.rng = rng
        self.buffer = FeedbackBuffer(config.buffer_capacity, history, network.action_dim, rng=rng, feature_units=network.config.state_units)
        self.optimizer = self._make_optimizer(network.policy_parameters(self.trained_heads))
        self._budget = 0.0

    def _make_optimizer(self, parameters: list) -> torch.optim.Optimizer:
        optimizer = torch.optim.Adam if self.config.optimizer == "adam" else torch.optim.SGD
        return optimizer(parameters, lr=self.config.learning_rate)

    def label(self, step: PolicyStep) -> np.ndarray | None:
        """The label this step adds to D: the teacher's action where it intervened."""
        return step.teacher_action

    def _head_loss(self, head: torch.nn.Module, states: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """'action' loss: the base's 0.5 * MSE on the tanh output. 'preactivation': 0.5 * MSE
        between FC7's pre-tanh output and atanh of the label clipped to +-LABEL_LIMIT, whose
        gradient does not vanish where the output is saturated on the wrong side."""
        if self.config.loss == "action":
            return super()._head_loss(head, states, targets)
        target = torch.atanh(targets.clamp(-LABEL_LIMIT, LABEL_LIMIT))
        return 0.5 * torch.mean((head.preactivation(states) - target) ** 2)

    def _sgd_target(self, targets: torch.Tensor) -> tuple[bool, torch.Tensor] | None:
        if self.config.loss == "action":
            return False, targets
        return True, torch.atanh(targets.clamp(-LABEL_LIMIT, LABEL_LIMIT))

    def train(self, iterations: int) -> None:
        """``iterations`` mini-batch updates on D (an episode-end fit is never declined, but none runs
        while learning rests)."""
        if len(self.buffer) < self.config.replay_start or self.resting:
            return
        for _ in range(iterations):
            self._fit(self.buffer.sample_indices(self.config.batch))

    def _update(self, step: PolicyStep) -> None:
        label = self.label(step)
        if label is not None:
            target = np.clip(np.asarray(label, dtype=np.float32), -1.0, 1.0)
            self.buffer.add(step.frames, step.actions, step.valid, target, step=step.step)
        self._budget += self.config.updates_per_step
        if self._budget >= 1.0:
            self.train(int(self._budget))
            self._budget -= int(self._budget)

    def end_episode(self) -> None:
        self.train(self.config.episode_end_iterations)
