"""Replay buffers: transitions for the world model, corrections for the policy.

Frames are stored as uint8 (64x64 = 4 KiB each) and returned as float32 in [0, 1].

    SequenceBuffer  every step's (frame, action), tagged by episode; samples length-tau windows
                    that never cross an episode boundary -> SequenceBatch
    FeedbackBuffer  each correction with its raw history (last tau frames and actions and the
                    current frame), so s_t is recomputed with the current world model
                    -> FeedbackBatch
    History         the current episode's last tau frames and actions (a PolicyStep's history)

In the key press -> learner update flow, a correction reaches the FeedbackBuffer with the History
it was given in; in the env step -> browser frame flow, each frame enters the SequenceBuffer (and
the History) as ``studio.envs.to_uint8`` stores it, the same rounding the session folder keeps.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from studio.envs.wrappers import to_uint8


def _to_float(frames: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(frames.astype(np.float32) / 255.0)


class SequenceBatch(NamedTuple):
    frames: torch.Tensor  # (B, T+1, 64, 64) o_k..o_{k+T}
    actions: torch.Tensor  # (B, T, A) a_k..a_{k+T-1}


class FeedbackBatch(NamedTuple):
    frames: torch.Tensor  # (B, T+1, 64, 64) history frames, the current frame last
    actions: torch.Tensor  # (B, T, A) history actions
    valid: torch.Tensor  # (B, T) 1 where the history step is inside the episode
    targets: torch.Tensor  # (B, A) the label, in normalised action units


class History:
    """The current episode's last tau frames and actions, for building feedback samples.

    ``reset(o_0)`` at each episode's start; ``push(a_t, o_{t+1})`` once a_t was executed;
    ``snapshot()`` gives copies of (frames, actions, valid) for a PolicyStep.
    """

    def __init__(self, length: int, action_dim: int, image_size: int = 64) -> None:
        self.length = length
        self.frames = np.zeros((length + 1, image_size, image_size), dtype=np.uint8)
        self.actions = np.zeros((length, action_dim), dtype=np.float32)
        self.valid = np.zeros(length, dtype=np.float32)

    def reset(self, obs: np.ndarray) -> None:
        self.frames[:] = 0
        self.actions[:] = 0
        self.valid[:] = 0
        self.frames[-1] = to_uint8(obs)

    def push(self, action: np.ndarray, next_obs: np.ndarray) -> None:
        """Record that a_t was executed and o_{t+1} observed."""
        self.frames = np.roll(self.frames, -1, axis=0)
        self.actions = np.roll(self.actions, -1, axis=0)
        self.valid = np.roll(self.valid, -1)
        self.actions[-1] = action
        self.valid[-1] = 1.0
        self.frames[-1] = to_uint8(next_obs)

    def snapshot(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.frames.copy(), self.actions.copy(), self.valid.copy()


WITHDRAWN = -2  # FeedbackBuffer.steps of a sample an undo took back


class _CompactPickle:
    """Pickles only the filled rows of a ring buffer's preallocated arrays (a checkpoint of a
    short session must not carry hundreds of MB of zeros); unpickling allocates them again."""

    _ring: dict[str, float] = {}  # array attribute -> the value of its unused rows

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        for name in self._ring:
            state[name] = state[name][: len(self)]  # a view: the pickler writes it, nothing is copied here
        return state

    def __setstate__(self, state: dict) -> None:
        for name, fill in self._ring.items():
            rows = state[name]
            full = np.full((state["capacity"], *rows.shape[1:]), fill, dtype=rows.dtype)
            full[: len(rows)] = rows
            state[name] = full
        self.__dict__.update(state)


class SequenceBuffer(_CompactPickle):
    """Ring buffer of transitions for world-model training.

    Record j holds frame o_j and the action a_j executed from it (NaN-free zeros for an
    episode's last frame, flagged by ``has_action``). A window k..k+T is valid when all its
    records belong to one episode and records k..k+T-1 have actions.

    Args:
        capacity: records kept; the oldest are overwritten.
        action_dim: action dimensions.
        rng: the generator that samples windows.
    """

    _ring = {"frames": 0, "actions": 0.0, "has_action": False, "episode": -1}

    def __init__(self, capacity: int, action_dim: int, *, rng: np.random.Generator, image_size: int = 64) -> None:
        self.capacity = capacity
        self.rng = rng
        self.frames = np.zeros((capacity, image_size, image_size), dtype=np.uint8)
        self.actions = np.zeros((capacity, action_dim), dtype=np.float32)
        self.has_action = np.zeros(capacity, dtype=bool)
        self.episode = np.full(capacity, -1, dtype=np.int64)
        self.total = 0  # records ever written
        self._episode = -1

    def __len__(self) -> int:
        return min(self.total, self.capacity)

    def start_episode(self, obs: np.ndarray) -> None:
        self._episode += 1
        self._write(obs)

    def add(self, action: np.ndarray, next_obs: np.ndarray) -> None:
        """a_t was executed from the last written frame and o_{t+1} observed."""
        self.actions[(self.total - 1) % self.capacity] = action
        self.has_action[(self.total - 1) % self.capacity] = True
        self._write(next_obs)

    def _write(self, obs: np.ndarray) -> None:
        i = self.total % self.capacity
        self.frames[i] = to_uint8(obs)
        self.actions[i] = 0.0
        self.has_action[i] = False
        self.episode[i] = self._episode
        self.total += 1

    def _valid_starts(self, candidates: np.ndarray, length: int) -> np.ndarray:
        """Which absolute start indices k have a valid window k..k+length."""
        idx = (candidates[:, None] + np.arange(length + 1)[None, :]) % self.capacity
        same_episode = np.all(self.episode[idx] == self.episode[idx[:, :1]], axis=1)
        acted = np.all(self.has_action[idx[:, :-1]], axis=1)
        return same_episode & acted

    def sample(self, batch: int, length: int, *, upto: int | None = None, margin: int = 0) -> SequenceBatch | None:
        """``batch`` windows of ``length`` steps, uniformly over valid starts; None if none exist.

        ``upto`` limits sampling to the records written before that total and ``margin`` skips
        the oldest records that up to ``margin`` later writes may overwrite, so a reader in
        another thread sees only records that stay fixed while it reads.
        """
        total = self.total if upto is None else upto
        oldest = max(0, total + margin - self.capacity)
        newest_start = total - 1 - length
        if newest_start < oldest:
            return None
        chosen: list[np.ndarray] = []
        have = 0
        for _ in range(20):  # rejection sampling; almost every start is valid in long episodes
            candidates = self.rng.integers(oldest, newest_start + 1, size=batch * 2)
            good = candidates[self._valid_starts(candidates, length)]
            chosen.append(good)
            have += len(good)
            if have >= batch:
                break
        starts = np.concatenate(chosen)[:batch]
        if len(starts) == 0:
            return None
        idx = (starts[:, None] + np.arange(length + 1)[None, :]) % self.capacity
        return SequenceBatch(_to_float(self.frames[idx]), torch.from_numpy(self.actions[idx[:, :-1]]))


class FeedbackBuffer(_CompactPickle):
    """The corrections a policy learns from, each with the raw history it was given in, and a
    cache of its state representation s_t.

    Recomputing s_t from the raw history (11 frame encodings and an LSTM pass) costs about four
    times the policy update it feeds, so each sample keeps the s_t it was last given with the
    world-model iteration count it was computed at (``features``, ``features_at``; -1: never).
    The learner recomputes it when the world model has moved on (``Learner.states``).

    Args:
        capacity: samples kept (oldest overwritten).
        history: tau.
        action_dim: action dimensions.
        rng: the generator that samples mini-batches.
        feature_units: size of s_t (the network's state_units).
    """

    _ring = {"frames": 0, "actions": 0.0, "valid": 0.0, "targets": 0.0, "features": 0.0, "features_at": -1, "steps": -1}

    def __init__(
        self, capacity: int, history: int, action_dim: int, *, rng: np.random.Generator, image_size: int = 64, feature_units: int = 1000
    ) -> None:
        self.capacity = capacity
        self.rng = rng
        self.frames = np.zeros((capacity, history + 1, image_size, image_size), dtype=np.uint8)
        self.actions = np.zeros((capacity, history, action_dim), dtype=np.float32)
        self.valid = np.zeros((capacity, history), dtype=np.float32)
        self.targets = np.zeros((capacity, action_dim), dtype=np.float32)
        self.features = np.zeros((capacity, feature_units), dtype=np.float32)
        self.features_at = np.full(capacity, -1, dtype=np.int64)
        self.steps = np.full(capacity, -1, dtype=np.int64)  # the step each row labels (-1: not said; WITHDRAWN)
        self.total = 0

    def __setstate__(self, state: dict) -> None:
        rows = len(state["targets"])
        if "features" not in state:  # a checkpoint written before the cache existed: every entry stale
            state["features"] = np.zeros((rows, 1000), dtype=np.float32)
            state["features_at"] = np.full(rows, -1, dtype=np.int64)
        if "steps" not in state:  # a checkpoint written before undo: its rows' steps are not known
            state["steps"] = np.full(rows, -1, dtype=np.int64)
        super().__setstate__(state)

    def __len__(self) -> int:
        return min(self.total, self.capacity)

    def empty_like(self) -> FeedbackBuffer:
        """An empty buffer of the same shapes that samples from the same generator (a new stage's)."""
        return FeedbackBuffer(
            self.capacity,
            self.actions.shape[1],
            self.actions.shape[2],
            rng=self.rng,
            image_size=self.frames.shape[2],
            feature_units=self.features.shape[1],
        )

    def add(self, frames: np.ndarray, actions: np.ndarray, valid: np.ndarray, target: np.ndarray, step: int = -1) -> int:
        """Store a sample (``step``: the control step it labels, what ``withdraw`` goes by); its row."""
        i = self.total % self.capacity
        self.frames[i], self.actions[i], self.valid[i], self.targets[i] = frames, actions, valid, target
        self.features_at[i], self.steps[i] = -1, step
        self.total += 1
        return i

    @property
    def live(self) -> int:
        """Samples a mini-batch can draw (withdrawn ones excluded)."""
        return int(np.count_nonzero(self.steps[: len(self)] != WITHDRAWN))

    def withdraw(self, from_step: int) -> int:
        """Take back every sample labelling step ``from_step`` or later (an undo); how many.

        Steps only grow in the order samples are stored, so they are the newest rows: the write
        position moves back over them, and the next samples take their places. Where the ring had
        already wrapped, the rows they overwrote are gone; the withdrawn rows stay marked WITHDRAWN
        (never drawn) until they are written again."""
        count = 0
        while count < len(self) and self.steps[(self.total - 1 - count) % self.capacity] >= from_step:
            count += 1
        for back in range(count):
            self.steps[(self.total - 1 - back) % self.capacity] = WITHDRAWN
        self.total -= count
        return count

    def batch(self, indices: np.ndarray) -> FeedbackBatch:
        return FeedbackBatch(
            _to_float(self.frames[indices]),
            torch.from_numpy(self.actions[indices]),
            torch.from_numpy(self.valid[indices]),
            torch.from_numpy(self.targets[indices]),
        )

    def sample_indices(self, batch: int) -> np.ndarray:
        live = self.steps[: len(self)] != WITHDRAWN
        if live.all():
            return self.rng.integers(0, len(self), size=batch)
        rows = np.flatnonzero(live)
        return rows[self.rng.integers(0, len(rows), size=batch)]

    def sample(self, batch: int) -> FeedbackBatch:
        return self.batch(self.sample_indices(batch))
