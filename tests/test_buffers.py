"""Sequence windows never cross an episode boundary; histories pad the episode start."""

import numpy as np

from studio.learners.buffers import FeedbackBuffer, History, SequenceBuffer


def _frame(value: int) -> np.ndarray:
    return np.full((64, 64), value / 255.0, dtype=np.float32)


def test_sequences_stay_inside_one_episode_and_keep_order(rng):
    buffer = SequenceBuffer(capacity=64, action_dim=1, rng=rng)
    value = 0
    for length in (5, 30, 3, 40, 12):  # several episodes, some shorter than a window; wraps the ring
        buffer.start_episode(_frame(value))
        for _ in range(length):
            value += 1
            buffer.add(np.array([value], np.float32), _frame(value))
        value += 3  # a jump between episodes: a window across the boundary would show it
    batch = buffer.sample(200, 10)
    frames = np.rint(batch.frames.numpy()[:, :, 0, 0] * 255)
    actions = batch.actions.numpy()[:, :, 0]
    assert frames.shape == (200, 11)
    # within one episode, frame values rise by exactly 1 per step and a_j led to frame j+1
    assert np.all(np.diff(frames, axis=1) == 1)
    np.testing.assert_array_equal(actions, frames[:, 1:])


def test_no_window_when_episodes_are_too_short(rng):
    buffer = SequenceBuffer(capacity=100, action_dim=1, rng=rng)
    for _ in range(5):
        buffer.start_episode(_frame(0))
        for k in range(4):
            buffer.add(np.zeros(1, np.float32), _frame(k))
    assert buffer.sample(8, 10) is None


def test_history_pads_the_episode_start_with_invalid_steps():
    history = History(length=3, action_dim=1)
    history.reset(_frame(10))
    history.push(np.array([0.5], np.float32), _frame(11))
    frames, actions, valid = history.snapshot()
    np.testing.assert_array_equal(valid, [0, 0, 1])
    assert np.rint(frames[-1, 0, 0]) == 11 and np.rint(frames[-2, 0, 0]) == 10
    assert actions[-1, 0] == 0.5


def test_feedback_buffer_overwrites_the_oldest(rng):
    buffer = FeedbackBuffer(capacity=3, history=2, action_dim=1, rng=rng)
    for k in range(5):
        buffer.add(np.zeros((3, 64, 64), np.uint8), np.zeros((2, 1)), np.ones(2), np.array([k], np.float32))
    assert len(buffer) == 3
    assert sorted(buffer.targets[:, 0].tolist()) == [2.0, 3.0, 4.0]


def test_withdraw_takes_back_the_newest_samples_and_the_next_ones_take_their_place():
    from studio.learners.buffers import FeedbackBuffer

    buffer = FeedbackBuffer(6, 2, 1, rng=np.random.default_rng(0), feature_units=4)
    frames, actions, valid = np.zeros((3, 64, 64), np.uint8), np.zeros((2, 1), np.float32), np.ones(2, np.float32)
    for step in range(1, 5):
        buffer.add(frames, actions, valid, np.array([step], np.float32), step=step)
    assert buffer.withdraw(3) == 2 and len(buffer) == 2 and buffer.live == 2
    assert set(buffer.targets[buffer.sample_indices(50)].ravel()) == {1.0, 2.0}
    buffer.add(frames, actions, valid, np.array([9.0], np.float32), step=9)
    assert len(buffer) == 3 and buffer.targets[2, 0] == 9.0
    # a wrapped ring: the withdrawn rows are never drawn until written again
    for step in range(10, 17):
        buffer.add(frames, actions, valid, np.array([step], np.float32), step=step)
    assert buffer.withdraw(15) == 2 and buffer.live == 4
    drawn = set(buffer.targets[buffer.sample_indices(200)].ravel())
    assert drawn == {11.0, 12.0, 13.0, 14.0}
    assert buffer.withdraw(100) == 0  # nothing that late
