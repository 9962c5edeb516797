"""The Learner interface every learning rule implements (D-COACH, HG-DAgger, DAgger).

Each control step the loop decides the executed action itself (``studio.runtime.step``: who drives
is the method's, ``studio.core.methods``), then hands the learner the step (``update``). A public method does the bookkeeping and calls the rule's ``_update()``
(template method); ``end_episode()`` is where rules that train in bursts do so.

In the key press -> learner update flow the learner is the end: what a key or an answer means
(h or an action) is decided before it (``studio.runtime.keys``), and so is who drives the env
(``studio.runtime.step``); the rule learns from it.
"""

from __future__ import annotations

import collections
import copy
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import torch

from studio.learners.buffers import FeedbackBatch, FeedbackBuffer
from studio.model import Network


class Correction(NamedTuple):
    """A teacher's answer for one step, as the learning rule reads it (``studio.runtime.keys.interpret``
    makes it from a key; the simulated teacher answers with it): h (A,) in {-1, 0, 1} and/or an
    action (A,) in [-1, 1]."""

    h: np.ndarray
    action: np.ndarray | None = None
    erred: bool = False  # the simulated teacher made a mistake in this answer
    late: int | None = None  # it judges the step this many before its own (a person's press); None: the rule's --reaction-steps


class PolicyStep(NamedTuple):
    """What a learner sees of one control step.

    frames (T+1, 64, 64) uint8, actions (T, A), valid (T,): the raw history, current frame last.
    agent_action (A,): the policy's action in [-1, 1]. h (A,): the relative correction in {-1, 0, 1}
    (zeros when none). teacher_action (A,) or None: the teacher's action in [-1, 1] where it gave
    one (HG-DAgger's intervention, DAgger's label). step: the step it is (from 1). late: a correction
    that judges the step this many before it (a person's press, ``Correction.late``); None: the rule's
    own ``reaction_steps``.
    """

    frames: np.ndarray
    actions: np.ndarray
    valid: np.ndarray
    agent_action: np.ndarray
    h: np.ndarray
    step: int
    teacher_action: np.ndarray | None = None
    late: int | None = None


UNDO_SNAPSHOT_STEPS = 20  # an undo copy of the weights at most once per 20 steps of corrections (1 s at 20 Hz)
UNDO_SNAPSHOTS = 8  # copies kept: an undo reaches back over the last 8 bursts of corrections


def _always() -> bool:
    return True


def _nothing() -> None:
    pass


def is_correction(h: np.ndarray, teacher_action: np.ndarray | None) -> bool:
    """Whether a step's answer corrects: a teacher action, or an h that is not all zeros (the one test)."""
    return teacher_action is not None or bool(np.any(h != 0))


def has_feedback(step: PolicyStep) -> bool:
    return is_correction(step.h, step.teacher_action)


class Learner:
    """Shapes ``network.policy`` from teacher feedback.

    Subclasses set ``self.optimizer`` over ``network.policy_parameters()`` and implement
    ``_update``.
    """

    optimizer: torch.optim.Optimizer

    buffer: FeedbackBuffer

    # fit with ``PolicyHead.sgd_step`` where the rule and optimiser allow it (``_sgd_rate``); False: autograd always
    fused = True

    def __init__(self, *, network: Network, feature_refresh: int = 0, rest_after: int = 0) -> None:
        self.network = network
        self.feature_refresh = feature_refresh
        # rest: once the teacher has been quiet ``rest_after`` steps (0: never), nothing but a correction
        # changes the policy, and whoever runs the world model stops training it too (``resting``)
        self.rest_after = rest_after
        self.newest_step = 0  # the newest step handed to ``update``
        self.last_correction_step: int | None = None  # the newest step with feedback
        self.rested_steps = 0  # steps handed over while resting, in all
        self.world_model_version = 0  # world-model iterations in network's weights; its trainer's owner sets it
        self.updates = 0
        self.feedback_steps = 0
        self.features_computed = 0  # stored samples whose s_t was (re)computed from the raw history
        self.replays_dropped = 0  # replay updates a scheduler declined (``may_replay``)
        # wall seconds in updates (features excluded) and in recomputing features: a served session's
        # measured costs per update and per row (studio calibrate)
        self.update_seconds = 0.0
        self.feature_seconds = 0.0
        self.may_replay: Callable[[], bool] = _always  # a scheduler's rule (not saved with the learner)
        # called once a correction's own update is in the weights, before any replay: serve publishes
        # them then, so the actor does not wait for the replays (not saved with the learner)
        self.on_correction_fitted: Callable[[], None] = _nothing
        self.last_loss = float("nan")
        # stages (``network.heads``): the current stage's head learns from ``buffer``; the kept heads of
        # earlier stages (``enter_stage(keep="learning")``) from their own stages' buffers
        self.stage = 0
        self.kept: tuple[int, ...] = ()
        self.stage_buffers: list[FeedbackBuffer] = []
        # undo: (step, the weights before that step's correction), at most one a second of corrections
        self._undo: collections.deque = collections.deque(maxlen=UNDO_SNAPSHOTS)
        self.withdrawn = 0  # samples taken back by undos, in all
        self.undo_copies = True  # keep the weight copies an undo sets back to (simulate, which has no undo, does not)

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        del state["may_replay"], state["on_correction_fitted"]
        state["_undo"] = collections.deque(maxlen=UNDO_SNAPSHOTS)  # weight copies are not checkpointed
        return state

    def __setstate__(self, state: dict) -> None:
        # checkpoints written before the feature cache lack its counters
        defaults = {
            "undo_copies": True,
            "withdrawn": 0,
            "feature_refresh": 0,
            "world_model_version": 0,
            "features_computed": 0,
            "replays_dropped": 0,
            "update_seconds": 0.0,
            "feature_seconds": 0.0,
            "stage": 0,
            "kept": (),
            "stage_buffers": [],
            "rest_after": 0,
            "newest_step": 0,
            "last_correction_step": None,
            "rested_steps": 0,
        }
        self.__dict__.update({**defaults, **state, "may_replay": _always, "on_correction_fitted": _nothing})
        if "_undo" not in state:
            self._undo = collections.deque(maxlen=UNDO_SNAPSHOTS)

    @property
    def trained_heads(self) -> tuple[int, ...] | None:
        """The stage heads the optimiser updates (None without stages: the one head)."""
        return None if self.network.heads is None else (self.stage, *self.kept)

    def _make_optimizer(self, parameters: list) -> torch.optim.Optimizer:
        """The rule's optimiser over ``parameters``."""
        raise NotImplementedError

    def enter_stage(self, stage: int, *, keep: str = "frozen") -> None:
        """From now on train stage ``stage``'s head on a fresh buffer of that stage's corrections.
        The heads of the stages before it stay frozen, or (``keep="learning"``) go on learning from
        their own buffers, a mini-batch of those beside each update. Cached features are dropped."""
        if self.network.heads is None:
            raise ValueError("enter_stage needs a network with stage heads")
        self.stage_buffers = self.stage_buffers or [self.buffer]
        while len(self.stage_buffers) <= stage:
            self.stage_buffers.append(self.buffer.empty_like())
        self.stage = stage
        self.buffer = self.stage_buffers[stage]
        self.kept = tuple(range(stage)) if keep == "learning" else ()
        for buffer in self.stage_buffers:
            buffer.features_at[:] = -1
        self.optimizer = self._make_optimizer(self.network.policy_parameters(self.trained_heads))

    @property
    def resting(self) -> bool:
        """Whether learning rests: the teacher has given no correction for ``rest_after`` steps (and gave
        one before). While it rests no replay or mini-batch fit runs, and the world model's owner
        (simulate's budget, serve's learner thread) trains no world-model iteration, so the policy acts
        exactly as it was taught; the next correction wakes it."""
        return (
            self.rest_after > 0
            and self.last_correction_step is not None
            and self.newest_step - self.last_correction_step >= self.rest_after
        )

    def update(self, step: PolicyStep) -> None:
        self.newest_step = step.step
        if has_feedback(step):
            self.last_correction_step = step.step
            self.feedback_steps += 1
            if self.undo_copies and (not self._undo or self._undo[-1][0] <= step.step - UNDO_SNAPSHOT_STEPS):
                self._undo.append((step.step, self._undo_state()))
        elif self.resting:
            self.rested_steps += 1
        self._update(step)

    # -- undo: a person takes back the corrections of the last few seconds -----------------------
    def _undo_state(self) -> dict:
        """What an undo sets back: the policy's weights and its optimiser's state (copies)."""
        return {
            "policy": {k: v.detach().clone() for k, v in self.network.policy.state_dict().items()},
            "optimizer": copy.deepcopy(self.optimizer.state_dict()),
        }

    def _restore_undo_state(self, state: dict) -> None:
        self.network.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])

    def withdraw(self, from_step: int) -> dict:
        """Take back every correction of step ``from_step`` on: out of the buffer, and the policy set back
        to its weights from before the first of them (the newest copy taken at or before it; the
        corrections between that copy and it stay in the buffer and the replays fit them again).
        Returns what was done: ``samples`` withdrawn, ``first`` step withdrawn, ``set_back_to``
        (the step whose weights were restored, or None where no copy was old enough)."""
        steps = self.buffer.steps[: len(self.buffer)]
        taken = steps[steps >= from_step]
        first = int(taken.min()) if len(taken) else None
        samples = self.buffer.withdraw(from_step)
        self.withdrawn += samples
        set_back_to = None
        if first is not None:
            while self._undo and self._undo[-1][0] > first:
                self._undo.pop()
            if self._undo:
                set_back_to, state = self._undo[-1]
                self._restore_undo_state(state)
        self._after_withdraw()
        return {"samples": samples, "first": first, "set_back_to": set_back_to}

    def _after_withdraw(self) -> None:
        """A rule's own state that an undo resets (D-COACH: the steps waiting for credit)."""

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

    def states(self, indices: np.ndarray, buffer: FeedbackBuffer | None = None) -> torch.Tensor:
        """s_t of the stored samples ``indices``, from the buffer's cache where it is fresh.

        A cached s_t is recomputed (all stale rows in one batched pass) once the world model has
        made more than ``feature_refresh`` iterations since it was computed; 0 recomputes it
        after any change, which is exactly the paper's recompute-every-time. DPL, whose policy
        loss trains the encoder and LSTM, always recomputes with gradients.
        """
        buffer = self.buffer if buffer is None else buffer
        if self.network.policy_reaches_world_model:
            return self.policy_states(buffer.batch(indices))
        at = buffer.features_at[indices]
        stale = (at < 0) | (at < self.world_model_version - self.feature_refresh)
        if stale.any():
            started = time.perf_counter()
            rows = np.unique(indices[stale])
            with torch.no_grad(), self.network.training_precision():
                fresh = self.policy_states(buffer.batch(rows))
            buffer.features[rows] = fresh.float().numpy()
            buffer.features_at[rows] = self.world_model_version
            self.features_computed += len(rows)
            self.feature_seconds += time.perf_counter() - started
        return torch.from_numpy(buffer.features[indices])

    def _loss(self, indices: np.ndarray) -> torch.Tensor:
        """The rule's loss (``_head_loss``) on stored samples. With stages: the current stage's head
        on its dims, plus each kept head on as many samples of its own stage's buffer."""
        if self.network.heads is None:
            return self._head_loss(self.network.policy, self.states(indices), torch.from_numpy(self.buffer.targets[indices]))
        loss, buffers = None, self.stage_buffers or [self.buffer]
        for head in (self.stage, *self.kept):
            buffer = buffers[head]
            rows = indices if head == self.stage else buffer.sample_indices(len(indices)) if len(buffer) else None
            if rows is None:
                continue
            dims = list(self.network.policy.dims[head])
            part = self._head_loss(
                self.network.policy.heads[head], self.states(rows, buffer), torch.from_numpy(buffer.targets[rows][:, dims])
            )
            loss = part if loss is None else loss + part
        return loss

    def _head_loss(self, head: torch.nn.Module, states: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """0.5 * MSE(head(s_t), label); a rule may fit another loss."""
        return 0.5 * torch.mean((head(states) - targets) ** 2)

    def _replay_allowed(self) -> bool:
        """Whether a replay may run now: not while learning rests, nor where the scheduler declines it
        (counted in ``replays_dropped``)."""
        if self.resting:
            return False
        if not self.may_replay():
            self.replays_dropped += 1
            return False
        return True

    def _replay(self, batch: int) -> None:
        """One update on a mini-batch from the buffer, unless ``_replay_allowed`` says no."""
        if self._replay_allowed():
            self._fit(self.buffer.sample_indices(batch))

    def _sgd_target(self, targets: torch.Tensor) -> tuple[bool, torch.Tensor] | None:
        """How ``PolicyHead.sgd_step`` fits this rule's loss: (on the pre-tanh output?, the target it
        fits); None where the rule's loss has no such form (autograd fits it)."""
        return (False, targets) if type(self)._head_loss is Learner._head_loss else None

    def _sgd_rate(self) -> float | None:
        """The learning rate where one fit can be ``PolicyHead.sgd_step``: one head, plain SGD (no
        momentum, weight decay or maximising), a world model the policy loss does not train; else None."""
        if not self.fused or self.network.heads is not None or self.network.policy_reaches_world_model:
            return None
        if type(self.optimizer) is not torch.optim.SGD or len(self.optimizer.param_groups) != 1:
            return None
        group = self.optimizer.param_groups[0]
        if group.get("momentum") or group.get("weight_decay") or group.get("maximize"):
            return None
        return float(group["lr"])

    def _fit(self, indices: np.ndarray) -> float:
        """One optimiser step on ``_loss`` over the stored samples ``indices``."""
        started, features = time.perf_counter(), self.feature_seconds
        rate = self._sgd_rate()
        fused = None if rate is None else self._sgd_target(torch.from_numpy(self.buffer.targets[indices]))
        if fused is not None:
            preactivation, target = fused
            self.last_loss = self.network.policy.sgd_step(self.states(indices), target, rate, preactivation=preactivation)
        else:
            loss = self._loss(indices)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            self.last_loss = loss.item()
        self.updates += 1
        self.update_seconds += time.perf_counter() - started - (self.feature_seconds - features)
        return self.last_loss
