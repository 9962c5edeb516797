"""The Learner interface every learning rule implements (D-COACH, HG-DAgger, DAgger).

Each control step the loop asks the learner which action to execute (``executed_action``: the
agent's, or the teacher's where the rule lets the teacher drive), then hands it the step
(``update``). A public method does the bookkeeping and calls the rule's ``_update()``
(template method); ``end_episode()`` is where rules that train in bursts do so.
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
    agent_action (A,): the policy's action in [-1, 1]. feedback (A,): D-COACH's h in {-1, 0, 1}
    (zeros when none). teacher_action (A,) or None: the teacher's action in [-1, 1] where it gave
    one (HG-DAgger's intervention, DAgger's label). step: total steps so far.
    """

    frames: np.ndarray
    actions: np.ndarray
    valid: np.ndarray
    agent_action: np.ndarray
    feedback: np.ndarray
    step: int
    teacher_action: np.ndarray | None = None


def has_feedback(step: PolicyStep) -> bool:
    return step.teacher_action is not None or bool(np.any(step.feedback != 0))


class Learner:
    """Shapes ``network.policy`` from teacher feedback.

    Subclasses set ``self.optimizer`` over ``network.policy_parameters()`` and implement
    ``_update``.
    """

    optimizer: torch.optim.Optimizer

    def __init__(self, *, network: Network) -> None:
        self.network = network
        self.updates = 0
        self.feedback_steps = 0
        self.last_loss = float("nan")

    def executed_action(self, agent_action: np.ndarray, teacher_action: np.ndarray | None, step: int) -> np.ndarray:
        """The action the env receives: the teacher's where it intervenes, else the agent's."""
        return agent_action if teacher_action is None else np.asarray(teacher_action, dtype=np.float32)

    def update(self, step: PolicyStep) -> None:
        if has_feedback(step):
            self.feedback_steps += 1
        self._update(step)

    def _update(self, step: PolicyStep) -> None:
        raise NotImplementedError

    def end_episode(self) -> None:
        """Called after each training episode."""

    def policy_states(self, batch: FeedbackBatch) -> torch.Tensor:
        """s_t recomputed from raw histories with the current world model.

        Gradients reach the world model only for DPL, whose encoder learns from the policy loss.
        """
        if self.network.policy_reaches_world_model:
            return self.network.policy_state(batch.frames, batch.actions, batch.valid)
        with torch.no_grad():
            return self.network.policy_state(batch.frames, batch.actions, batch.valid)

    def _loss(self, batch: FeedbackBatch) -> torch.Tensor:
        """0.5 * MSE(pi(s_t), label); a rule may fit another loss."""
        prediction = self.network.policy(self.policy_states(batch))
        return 0.5 * torch.mean((prediction - batch.targets) ** 2)

    def _fit(self, batch: FeedbackBatch) -> float:
        """One optimiser step on ``_loss``."""
        loss = self._loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.updates += 1
        self.last_loss = loss.item()
        return self.last_loss
