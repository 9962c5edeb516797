"""D-COACH (docs/method.md, Algorithm 2): learning from relative corrections.

On a step with feedback h: a_target = clip(a + h * e, -1, 1); one SGD update on that sample;
store (history, a_target); one update on a replay mini-batch. Every b steps: one more replay
mini-batch. Loss 0.5 * MSE(pi(s_t), a_target), s_t recomputed from the stored raw history.

With ``credit_steps`` k > 1 (an extension, not the paper's) a correction also labels the steps of
the episode just before it that no correction labelled, up to k - 1 of them (at most tau), each
with its own action moved by h * e: what was wrong a few steps ago, when a person began to react,
is labelled too. The correction and those steps are stored and fitted as one mini-batch.

With ``adaptive_error`` (an extension too) e is per action dim: a correction whose sign reverses
the last one in that dim (the action went past the teacher's) halves it, down to e / 8; one that
repeats the sign doubles it back up to e. It starts again at e where the last correction lies
outside the step's history (another episode, or more than tau steps ago). Corrections then bisect
toward the teacher's action instead of landing e past it each time.

With ``reaction_steps`` d > 0 (an extension too) a correction judges the step d steps before the one
it arrives on, a person's reaction time: the label is that step's action moved by e, stored with
that step's history, and ``credit_steps`` counts back from there. A held key so labels the steps d
before each held step, which is what the person saw when they pressed and released.
"""

from __future__ import annotations

import collections

import numpy as np
import torch

from studio.core.config import DCoachConfig
from studio.learners.base import Learner, PolicyStep
from studio.learners.buffers import FeedbackBuffer
from studio.model import Network


def corrected_action(action: np.ndarray, feedback: np.ndarray, error_magnitude: float | np.ndarray) -> np.ndarray:
    """The D-COACH label: the action moved by e in the direction of h, kept in [-1, 1]."""
    return np.clip(np.asarray(action, dtype=np.float32) + np.asarray(feedback, dtype=np.float32) * error_magnitude, -1.0, 1.0)


ADAPTIVE_FLOOR = 1.0 / 8.0  # adaptive_error: the smallest factor of e
MAX_LATE = 20  # the most steps before its own that a correction may judge (1 s at 20 Hz)


def _in_history(step: PolicyStep, earlier: int) -> bool:
    """Whether step number ``earlier`` lies in ``step``'s history: its episode, at most tau steps back
    (``step.valid`` counts the episode's steps before it, up to tau)."""
    return step.step - earlier <= int(step.valid.sum())


class DCoach(Learner):
    """D-COACH on top of a (separately trained) world model.

    Args:
        network: the shared network; only ``network.policy_parameters()`` are trained here.
        config: e, SGD learning rate, buffer and replay schedule.
        history: tau, the raw history stored with each correction.
        rng: samples replay mini-batches.
    """

    def __init__(
        self,
        *,
        network: Network,
        config: DCoachConfig,
        history: int,
        rng: np.random.Generator,
        feature_refresh: int = 0,
        rest_after: int = 0,
    ) -> None:
        super().__init__(network=network, feature_refresh=feature_refresh, rest_after=rest_after)
        self.config = config
        # the uncorrected steps a correction may label; within the tau steps that its history (``valid``) tells apart
        self.recent: collections.deque = collections.deque(maxlen=min(config.credit_steps - 1, history))
        self.scale = np.ones(network.action_dim, dtype=np.float32)  # adaptive_error: e's factor per dim
        self.signs = np.zeros(network.action_dim, dtype=np.float32)  # the last correction's sign per dim
        self.last_correction = -1  # its step
        # the last steps, back to the oldest one a correction arriving now may judge (reaction_steps, or a
        # person's press, which says how late it is: PolicyStep.late)
        self.lookback: collections.deque = collections.deque(maxlen=max(config.reaction_steps, MAX_LATE) + 1)
        self.buffer = FeedbackBuffer(config.buffer_capacity, history, network.action_dim, rng=rng, feature_units=network.config.state_units)
        self.optimizer = self._make_optimizer(network.policy_parameters(self.trained_heads))

    def _make_optimizer(self, parameters: list) -> torch.optim.Optimizer:
        return torch.optim.SGD(parameters, lr=self.config.learning_rate)

    def _replay_batch(self) -> None:
        if len(self.buffer) >= self.config.replay_start:
            self._replay(self.config.replay_batch)

    def __setstate__(self, state: dict) -> None:
        super().__setstate__(state)
        if "recent" not in state:  # a checkpoint from before credit_steps and adaptive_error
            self.recent = collections.deque(maxlen=max(0, getattr(self.config, "credit_steps", 1) - 1))
            self.scale = np.ones(self.network.action_dim, dtype=np.float32)
            self.signs = np.zeros(self.network.action_dim, dtype=np.float32)
            self.last_correction = -1
        if "lookback" not in state or self.lookback.maxlen <= MAX_LATE:  # a checkpoint from before presses said how late they are
            self.lookback = collections.deque(maxlen=max(getattr(self.config, "reaction_steps", 0), MAX_LATE) + 1)

    def enter_stage(self, stage: int, *, keep: str = "frozen") -> None:
        super().enter_stage(stage, keep=keep)
        self.recent.clear()  # the steps before the switch were another stage's
        self.last_correction = -1

    def _after_withdraw(self) -> None:
        self.recent.clear()  # the steps before a withdrawn correction wait for no credit
        self.lookback.clear()
        self.last_correction = -1
        self.scale[:] = 1.0
        self.signs[:] = 0.0

    def judged(self, step: PolicyStep) -> PolicyStep:
        """The step a correction arriving at ``step`` judges: ``step.late`` before it where the
        correction says (a person's press), else ``reaction_steps`` before it; the episode's first step
        where it began later (``lookback`` holds the recent steps, ``step`` the newest)."""
        late = self.config.reaction_steps if step.late is None else min(step.late, self.lookback.maxlen - 1)
        if late <= 0:
            return step
        reach = list(self.lookback)[-(late + 1) :]
        return next((s for s in reach if _in_history(step, s.step)), step)

    def credited(self, step: PolicyStep) -> list[PolicyStep]:
        """The steps a correction labels, ``step`` being the one it judges: the uncorrected ones of its
        episode just before it (at most credit_steps - 1; ``step.valid`` counts the episode's steps
        before it), then itself."""
        return [s for s in self.recent if _in_history(step, s.step) and s.step < step.step] + [step]

    def error_magnitude(self, step: PolicyStep) -> np.ndarray | float:
        """e for the correction at ``step``: the config's, or with ``adaptive_error`` its per-dim
        factor of it after this correction's signs (updated here)."""
        if not self.config.adaptive_error:
            return self.config.error_magnitude
        if not _in_history(step, self.last_correction):
            self.scale[:] = 1.0
            self.signs[:] = 0.0
        h = np.sign(step.h).astype(np.float32)
        given = h != 0
        reversed_, repeated = given & (self.signs == -h), given & (self.signs == h)
        self.scale[reversed_] = np.maximum(self.scale[reversed_] * 0.5, ADAPTIVE_FLOOR)
        self.scale[repeated] = np.minimum(self.scale[repeated] * 2.0, 1.0)
        self.signs[given] = h[given]
        self.last_correction = step.step
        return self.config.error_magnitude * self.scale

    @staticmethod
    def label(step: PolicyStep, feedback: np.ndarray, e: float | np.ndarray, exact: np.ndarray | None) -> np.ndarray:
        """The target ``step``'s action is fitted to: a + e * h, or where the teacher handed over its
        action (simulate's diagnostic --exact-labels) that action on the corrected dims."""
        target = corrected_action(step.agent_action, feedback, e)
        return target if exact is None else np.where(feedback != 0, exact, target).astype(np.float32)

    def _update(self, step: PolicyStep) -> None:
        self.lookback.append(step)
        if np.any(step.h != 0):
            e = self.error_magnitude(step)
            # each row is stored under the step the correction came on (what an undo of the last seconds takes back)
            rows = [
                self.buffer.add(s.frames, s.actions, s.valid, self.label(s, step.h, e, step.teacher_action), step=step.step)
                for s in self.credited(self.judged(step))
            ]
            self.recent.clear()  # labelled now
            self._fit(np.array(rows))  # the correction itself is never dropped
            self.on_correction_fitted()
            self._replay_batch()
        elif self.recent.maxlen:
            self.recent.append(step)
        if step.step % self.config.replay_every == 0:
            self._replay_batch()
