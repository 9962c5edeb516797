"""Learner checkpoints: big arrays go beside the pickle and come back equal; a generation cut short
by a crash is ignored and removed; the newest complete one wins."""

import numpy as np

from studio.learners.buffers import FeedbackBuffer
from studio.model import files as checkpoint


def test_a_checkpoint_round_trips_with_its_big_arrays_outside_the_pickle(tmp_path):
    buffer = FeedbackBuffer(5000, 10, 1, rng=np.random.default_rng(0))
    for i in range(300):
        buffer.add(
            np.full((11, 64, 64), i % 255, np.uint8),
            np.zeros((10, 1), np.float32),
            np.ones(10, np.float32),
            np.array([i / 300], np.float32),
        )
    folder = checkpoint.save(tmp_path / "checkpoints", {"buffer": buffer, "small": np.arange(5)})
    raw = sorted(p.name for p in folder.glob("array-*.bin"))
    assert raw and (folder / "state.pkl").stat().st_size < 100_000  # the frames are not in the pickle
    loaded = checkpoint.load(folder)
    assert loaded["buffer"].frames.shape == (5000, 11, 64, 64) and loaded["buffer"].total == 300
    np.testing.assert_array_equal(loaded["buffer"].frames[:300], buffer.frames[:300])
    np.testing.assert_array_equal(loaded["buffer"].targets[:300], buffer.targets[:300])
    np.testing.assert_array_equal(loaded["small"], np.arange(5))
    assert loaded["buffer"].sample(4).frames.shape == (4, 11, 64, 64)


def test_the_newest_complete_generation_wins_and_partial_ones_go(tmp_path):
    root = tmp_path / "checkpoints"
    first = checkpoint.save(root, {"n": 1})
    second = checkpoint.save(root, {"n": 2})
    assert not first.exists() and checkpoint.latest(root) == second  # the older one was removed
    partial = root / "gen-000009"
    partial.mkdir()
    (partial / "state.pkl").write_bytes(b"cut sh")  # a crash while writing: no 'done'
    assert checkpoint.latest(root) == second and checkpoint.load(checkpoint.latest(root)) == {"n": 2}
    checkpoint.remove_partial(root)
    assert not partial.exists() and second.exists()
    assert checkpoint.latest(tmp_path / "nothing") is None
