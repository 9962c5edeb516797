"""BD-COACH (batched D-COACH, from the same lab as D-COACH): relative corrections, relabelled by a
learned model of the teacher so that old labels never go stale.

D-COACH stores each correction's label a + e * h, made against the action of its time, and its
replay keeps fitting that label after the policy has moved on or the label has proved wrong. BD-COACH
stores (history, a, h) instead and learns a small *teacher model* H(s, a) -> h from them (0.5 * MSE
on the stored signs). Every policy update then labels its mini-batch against the policy as it is
now: for each stored s, a = pi(s), target = clip(a + e * H(s, a), -1, 1). A wrong sign among right
ones is averaged away by H (at 20 % mistakes E[h] is still 0.6 of the right sign), and a correction
already learned stops pulling (H says 0 near the teacher's action once its data say so).

The schedule is D-COACH's (``DCoachConfig``: e, the learning rate, the buffer, replay_start,
replay_batch, replay_every, credit_steps): on a correction, its rows are stored; until the buffer
holds replay_start rows they are fitted as D-COACH does (their own labels); after that one H update
on a mini-batch that includes them, then one policy update on a batch of relabelled rows beside the
new ones (whose labels are the teacher's own). Every replay_every steps one more H update and one
more relabelled batch. H is an MLP on the policy's input s_t (its cached features) and the action:
LayerNorm(s), [s, a] -> 256 -> 256 -> A, tanh; Adam. Its size and rate are constants here.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import nn

from studio.learners.base import PolicyStep
from studio.learners.dcoach import DCoach, corrected_action

TEACHER_HIDDEN = 256
TEACHER_LEARNING_RATE = 1e-3
TEACHER_BATCH = 32  # rows per teacher-model update (the policy's batch is replay_batch)


class TeacherModel(nn.Module):
    """H(s, a) -> the teacher's expected sign per action dim, in [-1, 1]."""

    def __init__(self, state_units: int, action_dim: int, hidden: int = TEACHER_HIDDEN) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(state_units)
        self.layers = nn.Sequential(
            nn.Linear(state_units + action_dim, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, action_dim),
            nn.Tanh(),
        )

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.layers(torch.cat([self.norm(state), action], dim=1))


class BDCoach(DCoach):
    """D-COACH whose replays are labelled by a learned teacher model (module docstring).

    Args: D-COACH's (network, config, history, rng, feature_refresh).
    """

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        network = self.network
        seed = int(self.buffer.rng.integers(2**31))  # from the rule's generator: a seed gives the same teacher model
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.teacher = TeacherModel(network.config.state_units, network.action_dim)
        self.teacher_optimizer = torch.optim.Adam(self.teacher.parameters(), lr=TEACHER_LEARNING_RATE)
        capacity = self.buffer.capacity
        self.taken = np.zeros((capacity, network.action_dim), np.float32)  # per buffer row: the action corrected
        self.signs_given = np.zeros((capacity, network.action_dim), np.float32)  # and the h it got
        self.teacher_updates = 0
        self.teacher_loss = float("nan")

    def enter_stage(self, stage: int, *, keep: str = "frozen") -> None:
        super().enter_stage(stage, keep=keep)
        # a fresh stage buffer: its rows are new, and the side arrays follow the current buffer's rows
        self.taken[:] = 0.0
        self.signs_given[:] = 0.0

    def _undo_state(self) -> dict:
        return {
            **super()._undo_state(),
            "teacher": copy.deepcopy(self.teacher.state_dict()),
            "teacher_optimizer": copy.deepcopy(self.teacher_optimizer.state_dict()),
        }

    def _restore_undo_state(self, state: dict) -> None:
        super()._restore_undo_state(state)
        self.teacher.load_state_dict(state["teacher"])
        self.teacher_optimizer.load_state_dict(state["teacher_optimizer"])

    def _update(self, step: PolicyStep) -> None:
        self.lookback.append(step)
        if np.any(step.h != 0):
            e = self.config.error_magnitude
            rows = []
            for s in self.credited(self.judged(step)):
                row = self.buffer.add(s.frames, s.actions, s.valid, self.label(s, step.h, e, step.teacher_action), step=step.step)
                self.taken[row], self.signs_given[row] = s.agent_action, np.sign(step.h)
                rows.append(row)
            self.recent.clear()
            rows = np.array(rows)
            if len(self.buffer) < self.config.replay_start:
                self._fit(rows)  # too few to model the teacher: D-COACH's own update
            else:
                self._teacher_update(rows)
                self._relabelled_fit(self.buffer.sample_indices(self.config.replay_batch), keep=rows)
            self.on_correction_fitted()
        elif self.recent.maxlen:
            self.recent.append(step)
        if step.step % self.config.replay_every == 0 and len(self.buffer) >= self.config.replay_start and self._replay_allowed():
            self._teacher_update(np.array([], dtype=np.int64))
            self._relabelled_fit(self.buffer.sample_indices(self.config.replay_batch))

    def _teacher_update(self, rows: np.ndarray) -> None:
        """One Adam step of H on a mini-batch of stored (s, a, h), ``rows`` among them."""
        count = max(0, min(TEACHER_BATCH, len(self.buffer)) - len(rows))
        batch = np.concatenate([rows, self.buffer.sample_indices(count)]) if count else rows
        states = self.states(batch)
        predicted = self.teacher(states, torch.from_numpy(self.taken[batch]))
        loss = 0.5 * torch.mean((predicted - torch.from_numpy(self.signs_given[batch])) ** 2)
        self.teacher_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.teacher_optimizer.step()
        self.teacher_updates += 1
        self.teacher_loss = loss.item()

    def _relabelled_fit(self, rows: np.ndarray, keep: np.ndarray | None = None) -> None:
        """Label ``rows`` against the policy as it is now, pi(s) + e * H(s, pi(s)), and fit them (with
        the rows ``keep``, whose stored labels are the teacher's own)."""
        rows = np.setdiff1d(rows, keep) if keep is not None else rows
        if len(rows):
            with torch.no_grad():
                states = self.states(rows)
                action = self.network.policy(states)
                h = self.teacher(states, action)
            self.buffer.targets[rows] = corrected_action(action.numpy(), h.numpy(), self.config.error_magnitude)
        fitted = rows if keep is None else np.concatenate([keep, rows])
        if len(fitted):
            self._fit(fitted)
