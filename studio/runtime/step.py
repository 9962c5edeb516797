"""One control step's decision, written once for every clock: `studio simulate` and a lockstep session
(``SeedRun.finish_step``) and a real-time session (``TeachingSession._tick``) all call ``decide``.

    agent action, the teacher's answer (a Correction), the history, the stage's taught dims
      -> the answer masked to the dims this stage teaches (the others' keys do nothing)
      -> the executed action: the method's Driver (studio.core.methods.Method.drives)
      -> the learner's PolicyStep, and whether the step corrects
      = StepOutcome

The step number a rule reads is fixed here too: ``step`` is the step being taken (from 1), and the
driver gets ``step - 1``, the steps taken before it (DAgger's beta(t) decays from t = 0).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from studio.core.methods import method as method_of
from studio.envs.stages import mask_feedback
from studio.learners.base import Correction, PolicyStep, is_correction
from studio.learners.buffers import History


class StepOutcome(NamedTuple):
    """What one step's answer comes to.

    correction: the answer as the rule reads it, masked to the stage's taught dims.
    executed (A,): the action the env receives.
    policy_step: what the learner gets (the history before the step, the agent's action, h, the teacher's action).
    corrects: whether the answer corrects (an h that is not all zeros, or a teacher's action).
    """

    correction: Correction
    executed: np.ndarray
    policy_step: PolicyStep
    corrects: bool


def mask_to_taught(correction: Correction, taught: np.ndarray | None, agent_action: np.ndarray) -> Correction:
    """The answer on the dims a stage teaches (``mask_feedback``); ``taught`` None: every dim is taught."""
    if taught is None:
        return correction
    h, action = mask_feedback(correction.h, correction.action, taught, agent_action)
    return correction._replace(h=h, action=action)


class Driver:
    """Who the env obeys, on the acting side (the control loop), never the learning rule itself.

    Args:
        drives: ``Method.drives``: "agent", "teacher" or "mixture".
        mix_rng: DAgger's mixture generator (drawn from every step, so the stream never depends on
            branches; only the driver draws from it).
        beta_decay: DAgger's beta(t) = exp(-beta_decay * t).
    """

    def __init__(self, drives: str, *, mix_rng: np.random.Generator | None = None, beta_decay: float = 0.0) -> None:
        if drives == "mixture" and mix_rng is None:
            raise ValueError("a mixture needs its generator")
        self.drives, self.mix_rng, self.beta_decay = drives, mix_rng, beta_decay

    @classmethod
    def of(cls, method: str, learner) -> Driver:
        """The driver of ``method``'s rule ``learner`` (DAgger's takes its mixture generator and decay)."""
        drives = method_of(method).drives
        if drives == "mixture":
            return cls(drives, mix_rng=learner.mix_rng, beta_decay=learner.config.beta_decay)
        return cls(drives)

    def beta(self, before: int) -> float:
        return math.exp(-self.beta_decay * before)

    def __call__(self, agent_action: np.ndarray, teacher_action: np.ndarray | None, before: int) -> np.ndarray:
        """The executed action, ``before`` steps into the run."""
        if self.drives == "mixture":
            draw = self.mix_rng.random()
            if teacher_action is None or draw >= self.beta(before):
                return agent_action
            return np.asarray(teacher_action, dtype=np.float32)
        if self.drives == "teacher" and teacher_action is not None:
            return np.asarray(teacher_action, dtype=np.float32)
        return agent_action


def decide(
    *, step: int, agent_action: np.ndarray, correction: Correction, history: History, driver: Driver, taught: np.ndarray | None = None
) -> StepOutcome:
    """Step ``step``'s outcome; ``history`` is the agent's before the step (its snapshot is taken here)."""
    correction = mask_to_taught(correction, taught, agent_action)
    executed = driver(agent_action, correction.action, step - 1)
    frames, actions, valid = history.snapshot()
    policy_step = PolicyStep(frames, actions, valid, agent_action, correction.h, step, correction.action, correction.late)
    return StepOutcome(correction, executed, policy_step, is_correction(correction.h, correction.action))
