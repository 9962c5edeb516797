"""Simulated teachers (docs/method.md), one per learning rule, from one oracle.

Each step the teacher computes the oracle's action (normalised to [-1, 1]) and compares it with
the agent's. A reaction delay makes its answer at step t judge what it saw at step t - delay.

    dcoach     with probability P(t) = alpha * exp(-lambda * t): h_i = sign(a_teacher,i - a_agent,i)
               where the gap exceeds the dead band theta
    hg_dagger  with probability P(t), where some |a_teacher,i - a_agent,i| > takeover_threshold:
               takes over, i.e. gives its action (executed and aggregated)
    dagger     gives its action every step (a label; the learner decides what is executed)

Mistakes have one meaning for every method: the answer points the wrong way.

    dcoach     the sign h_i flips (-h_i); only a non-zero sign can be a mistake, one per dimension
    hg_dagger  the demonstration is mirrored about the agent's action: clip(2 a_agent - a_teacher, -1, 1)
    dagger     the demonstration is mirrored about 0: -a_teacher

``demo_noise`` adds N(0, sigma^2) to every demonstration (HG-DAgger, DAgger) after that, clipped
to [-1, 1]: imprecision, which is not counted as a mistake. A step's answer is a mistake when its
"unit" (each sign for D-COACH, the demonstration for the other two) is in the erring state while
the teacher answers. The erring state, per unit:

    step   each step, independently, with probability p = error_prob
    burst  a two-state Markov chain that moves once every step, whether the teacher answers or not
           (a confused teacher stays confused while silent): erring -> correct with probability
           1/L, correct -> erring with probability p / (L (1 - p)), so runs of erring steps last L
           steps on average (geometric) and a fraction p of the steps is erring; the first step
           is drawn from that stationary distribution (erring with probability p), so every step
           is erring with probability p. It is not reset between episodes. L = error_burst_steps,
           and p <= L / (L + 1) so that the entry probability is at most 1.

So in both models the long-run fraction of erring steps is p, and because whether the teacher
answers is drawn independently of the erring state, so is the expected fraction of given answers
(D-COACH: of non-zero signs) that are mistakes. With ``error_until_step`` the teacher stops erring
from that step on (t counted as in P(t)). Every draw comes from the teacher's own generator, a
fixed count per step for a given config (1 + A uniforms; A normals more with demo noise), so
the stream never depends on what happened, and mistakes switched off give today's answers bit for
bit.
"""

from __future__ import annotations

import collections
import math

import numpy as np

from studio.core.config import TeacherConfig
from studio.core.methods import method as rule_of
from studio.envs import ImageObservation
from studio.learners.base import Correction
from studio.teachers.oracles import Oracle


class ErrorModel:
    """Which of a step's answer units (signs, or the demonstration) are mistakes.

    Args:
        config: error_prob, error_model, error_burst_steps, error_until_step.
    """

    def __init__(self, config: TeacherConfig) -> None:
        self.config = config
        self.erring: np.ndarray | None = None  # burst: each unit's state at the last step

    def advance(self, uniforms: np.ndarray, step: int) -> np.ndarray:
        """One step: each unit's erring state, from one uniform draw per unit."""
        p = self.config.error_prob
        if self.config.error_model == "burst" and self.erring is not None:
            length = self.config.error_burst_steps
            erring = np.where(self.erring, uniforms >= 1.0 / length, uniforms < p / (length * (1.0 - p)))
        else:  # per step, and the burst chain's first step (its stationary distribution)
            erring = uniforms < p
        if self.config.error_model == "burst":
            self.erring = erring
        until = self.config.error_until_step
        return erring if until is None or step < until else np.zeros_like(erring)


class SimulatedTeacher:
    """Corrections from an oracle.

    Args:
        oracle: ``function(env) -> action`` in env units.
        config: alpha, lambda, dead band, delay, takeover threshold, mistakes and demonstration noise.
        rng: every random draw of the teacher.
        method: which learning rule the answers are for (dcoach, hg_dagger, dagger).
    """

    def __init__(self, *, oracle: Oracle, config: TeacherConfig, rng: np.random.Generator, method: str = "dcoach") -> None:
        self.oracle = oracle
        self.config = config
        self.rng = rng
        self.method = method
        self.rule = rule_of(method)  # what its answers are and who drives (studio.core.methods)
        self.errors = ErrorModel(config)
        self._seen: collections.deque = collections.deque()

    def reset(self) -> None:
        """A new episode: what the teacher saw before is no longer relevant."""
        self._seen.clear()

    def probability(self, step: int) -> float:
        return self.config.alpha * math.exp(-self.config.decay * step)

    def teacher_action(self, env: ImageObservation) -> np.ndarray:
        """The oracle's action, normalised to [-1, 1]."""
        return env.normalize_action(self.oracle(env.env))

    def correct(
        self, env: ImageObservation, agent_action: np.ndarray, step: int, taught: np.ndarray | None = None, stage_start: int = 0
    ) -> Correction:
        """This step's answer for the teacher's learning rule. ``taught`` (A,) bool: a stage's taught
        dims (studio.envs.stages), the only ones the teacher judges and corrects; a demonstration
        keeps the agent's action elsewhere (which holds the stage's held values). None: every dim.
        ``stage_start``: the step the current stage began after; the feedback probability decays
        from there, so a new sub-task gets the teacher's full attention again."""
        agent_action = np.asarray(agent_action, dtype=np.float32)
        silent = Correction(np.zeros(len(agent_action), dtype=np.float32))
        self._seen.append((self.teacher_action(env), agent_action))
        draws = self.rng.random(1 + len(agent_action))  # drawn every step: the stream never depends on branches
        demonstrates = self.rule.reads_action
        noise = self.rng.standard_normal(len(agent_action)) if demonstrates and self.config.demo_noise > 0 else None
        erring = self.errors.advance(draws[1:2] if demonstrates else draws[1:], step)
        if len(self._seen) <= self.config.delay:
            return silent
        teacher, agent = self._seen.popleft()
        if taught is not None:  # a dim the teacher does not judge is never a gap
            teacher = np.where(taught, teacher, agent).astype(np.float32)
        if self.rule.drives == "mixture":  # DAgger's label on every step
            return self._kept(self._demonstrate(teacher, np.zeros_like(teacher), bool(erring[0]), noise), taught, agent)
        if draws[0] >= self.probability(step - stage_start):
            return silent
        gap = teacher - agent
        if self.rule.drives == "teacher":  # HG-DAgger takes over where the gap is wide
            if not np.any(np.abs(gap) > self.config.takeover_threshold):
                return silent
            return self._kept(self._demonstrate(teacher, agent, bool(erring[0]), noise), taught, agent)
        h = np.where(np.abs(gap) > self.config.deadband, np.sign(gap), 0.0)
        flip = erring & (h != 0)
        # the diagnostic --exact-labels: the oracle's action goes with the signs, for D-COACH to fit
        action = teacher.astype(np.float32) if self.config.exact_labels and np.any(h != 0) else None
        return Correction(np.where(flip, -h, h).astype(np.float32), action, erred=bool(flip.any()))

    def _demonstrate(self, teacher: np.ndarray, mirror: np.ndarray, erring: bool, noise: np.ndarray | None) -> Correction:
        """The teacher's action, or (a mistake) its mirror image about ``mirror``, then the noise."""
        action = np.clip(2.0 * mirror - teacher, -1.0, 1.0).astype(np.float32) if erring else teacher
        if noise is not None:
            action = np.clip(action + self.config.demo_noise * noise, -1.0, 1.0).astype(np.float32)
        return Correction(np.zeros(len(teacher), dtype=np.float32), action, erred=erring)

    @staticmethod
    def _kept(correction: Correction, taught: np.ndarray | None, agent: np.ndarray) -> Correction:
        """A demonstration with the agent's action on the dims outside ``taught`` (mistakes and noise
        only ever touch the taught dims)."""
        if taught is None:
            return correction
        return correction._replace(action=np.where(taught, correction.action, agent).astype(np.float32))

    def feedback(self, env: ImageObservation, agent_action: np.ndarray, step: int) -> np.ndarray:
        """D-COACH's h in {-1, 0, 1}^A for this step (zeros when the teacher stays silent)."""
        return self.correct(env, agent_action, step).h
