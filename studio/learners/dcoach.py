"""D-COACH (docs/method.md, Algorithm 2): learning from relative corrections.

On a step with feedback h: a_target = clip(a + h * e, -1, 1); one SGD update on that sample;
store (history, a_target); one update on a replay mini-batch. Every b steps: one more replay
mini-batch. Loss 0.5 * MSE(pi(s_t), a_target), s_t recomputed from the stored raw history.

With ``credit_steps`` k > 1 (an extension, not the paper's) a correction also labels the steps of
the episode just before it that no correction labelled, up to k - 1 of them, each with its own
action moved by h * e: what was wrong a step ago, when a person started to react, is labelled too.
The correction and those steps are stored and fitted as one mini-batch.
"""

from __future__ import annotations

import collections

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
        if config.credit_steps > history + 1:
            raise ValueError(f"--credit-steps {config.credit_steps} reaches past the history of {history} steps "
                             f"(at most {history + 1})")
        self.config = config
        self.recent: collections.deque = collections.deque(maxlen=config.credit_steps - 1)  # uncorrected steps
        self.buffer = FeedbackBuffer(config.buffer_capacity, history, network.action_dim, rng=rng,
                                     feature_units=network.config.state_units)
        self.optimizer = self._make_optimizer(network.policy_parameters(self.trained_heads))

    def _make_optimizer(self, parameters: list) -> torch.optim.Optimizer:
        return torch.optim.SGD(parameters, lr=self.config.learning_rate)

    def _replay_batch(self) -> None:
        if len(self.buffer) >= self.config.replay_start:
            self._replay(self.config.replay_batch)

    def __setstate__(self, state: dict) -> None:
        super().__setstate__(state)
        if "recent" not in state:  # a checkpoint from before credit_steps
            self.recent = collections.deque(maxlen=max(0, getattr(self.config, "credit_steps", 1) - 1))

    def enter_stage(self, stage: int, *, keep: str = "frozen") -> None:
        super().enter_stage(stage, keep=keep)
        self.recent.clear()  # the steps before the switch were another stage's

    def credited(self, step: PolicyStep) -> list[PolicyStep]:
        """The steps a correction at ``step`` labels: the uncorrected ones of its episode just before it
        (at most credit_steps - 1; ``step.valid`` counts the episode's steps before it), then itself."""
        episode_steps = int(step.valid.sum())
        return [s for s in self.recent if step.step - s.step <= episode_steps] + [step]

    def _update(self, step: PolicyStep) -> None:
        if np.any(step.feedback != 0):
            rows = [self.buffer.add(s.frames, s.actions, s.valid,
                                    corrected_action(s.agent_action, step.feedback, self.config.error_magnitude))
                    for s in self.credited(step)]
            self.recent.clear()  # labelled now
            self._fit(np.array(rows))  # the correction itself is never dropped
            self.on_correction_fitted()
            self._replay_batch()
        elif self.recent.maxlen:
            self.recent.append(step)
        if step.step % self.config.replay_every == 0:
            self._replay_batch()
