"""The keypoint encoder (``--encoder keypoints``): the paper's code plus the places where learned
feature maps peak, so that a few-pixel object keeps its position in the features."""

import numpy as np
import pytest
import torch

from studio.core.config import ModelConfig, SimulateConfig
from studio.core.errors import StudioError
from studio.model import Actor, Network
from studio.model.files import load_network, save_network


def test_the_keypoint_encoder_adds_sixteen_places_to_the_papers_code():
    conv = Network(ModelConfig(), action_dim=2)
    keypoints = Network(ModelConfig(encoder="keypoints"), action_dim=2)
    assert conv.encoding == 256 and keypoints.encoding == 256 + 32
    z = keypoints.encoder(torch.rand(5, 64, 64))
    assert z.shape == (5, 288)
    assert torch.all(z[:, 256:].abs() <= 1.0)  # (x, y) in [-1, 1]
    with pytest.raises(StudioError, match="--encoder"):
        ModelConfig(encoder="pixels")


def test_the_papers_encoder_leaves_configs_and_saved_networks_as_they_were(tmp_path):
    """A run at the default encoder keeps its config dict (and so its sweep name); a keypoint run's
    saved network rebuilds with its encoder."""
    assert "encoder" not in SimulateConfig().to_dict()["model"]
    config = SimulateConfig(model=ModelConfig(encoder="keypoints"), steps=10, eval_every=10)
    assert config.to_dict()["model"]["encoder"] == "keypoints"
    torch.manual_seed(0)
    network = Network(config.model, action_dim=2)
    path = tmp_path / "network.pt"
    save_network(path, {"state_dict": network.state_dict(), "action_dim": 2}, config.to_dict(), seed=0, last_returns=[0.0])
    loaded, _ = load_network(path)
    frame = np.random.default_rng(0).random((64, 64), dtype=np.float32)
    np.testing.assert_array_equal(Actor(loaded).act(frame), Actor(network).act(frame))


def _dot_frames(xs: np.ndarray, ys: np.ndarray, radius: float = 2.5) -> torch.Tensor:
    yy, xx = np.mgrid[0:64, 0:64]
    return torch.as_tensor(np.array([np.clip(radius + 0.5 - np.hypot(xx - x, yy - y), 0, 1) for x, y in zip(xs, ys)], np.float32))


def _best_correlations(network: Network, frames: torch.Tensor, truth: np.ndarray) -> tuple[float, float]:
    """The keypoints' x and y that follow ``truth`` most closely (|correlation|)."""
    with torch.no_grad():
        points = network.encoder(frames)[:, 256:].numpy()
    best = [max(abs(np.corrcoef(p, truth)[0, 1]) for p in points[:, half * 16 : half * 16 + 16].T if p.std() > 1e-6) for half in (0, 1)]
    return best[0], best[1]


def test_a_keypoint_reads_a_small_dot_across_the_picture_on_the_right_axis():
    """A 5 px dot moving right is followed by a keypoint's x and by none of the y's, and moving down
    the other way round: the soft-argmax reads the places of its maps, columns as x, rows as y."""
    torch.manual_seed(0)
    net = Network(ModelConfig(encoder="keypoints"), action_dim=1)
    along = np.linspace(8, 56, 25)
    still = np.full(25, 32.0)
    x_follows, y_follows = _best_correlations(net, _dot_frames(along, still), along)
    assert x_follows > 0.95 and y_follows < 0.5
    x_follows, y_follows = _best_correlations(net, _dot_frames(still, along), along)
    assert y_follows > 0.95 and x_follows < 0.5
