"""What the world model's decoder predicts (``--wm-target``): the frame (the paper), the change from
the current frame, or the current frame's pixels moved by a predicted flow; and the copy baseline
as the yardstick of prediction quality."""

import numpy as np
import pytest
import torch

from studio.core.config import ModelConfig
from studio.core.errors import StudioError
from studio.learners.world_model import PredictionQuality
from studio.model import Actor, Network


def moving_dots(rng: np.random.Generator, batch: int, steps: int, side: int = 64, radius: float = 4.0) -> torch.Tensor:
    """(batch, steps, side, side): a bright disc at a constant speed (up to 3 px a step), bouncing
    off the walls; each sequence its own start and speed, so only the frames tell the motion."""
    yy, xx = np.mgrid[0:side, 0:side]
    pos = rng.uniform(radius, side - radius, size=(batch, 2))
    vel = rng.uniform(-3, 3, size=(batch, 2))
    frames = np.zeros((batch, steps, side, side), np.float32)
    for t in range(steps):
        for b in range(batch):
            frames[b, t] = np.clip(radius + 0.5 - np.hypot(xx - pos[b, 0], yy - pos[b, 1]), 0, 1)
        pos += vel
        for d in range(2):
            out = (pos[:, d] < radius) | (pos[:, d] > side - radius)
            vel[out, d] *= -1
            pos[:, d] = np.clip(pos[:, d], radius, side - radius)
    return torch.as_tensor(frames)


def _zero_last_layer(network: Network) -> None:
    with torch.no_grad():
        for p in network.decoder.layers[-2].parameters():
            p.zero_()


def test_the_paper_network_stays_available_and_unknown_targets_are_refused():
    assert ModelConfig().wm_target == "frame"
    net = Network(ModelConfig(wm_target="frame"), action_dim=1)
    assert net.decoder.layers[-2].out_channels == 1 and not net.predicts_change
    with pytest.raises(StudioError, match="wm-target"):
        ModelConfig(wm_target="pixels")


@pytest.mark.parametrize("target", ["delta", "warp"])
def test_a_change_decoder_with_a_silent_last_layer_predicts_the_current_frame(target, rng):
    torch.manual_seed(0)
    net = Network(ModelConfig(wm_target=target), action_dim=1)
    assert net.predicts_change
    _zero_last_layer(net)
    frames = torch.as_tensor(rng.random((2, 4, 64, 64), dtype=np.float32))
    with torch.no_grad():
        copy = torch.mean((frames[:, -2] - frames[:, -1]) ** 2)
        assert net.world_model_loss(frames, torch.zeros(2, 3, 1)) == pytest.approx(float(copy), rel=1e-4)
        actor = Actor(net)
        actor.act(frames[0, 0].numpy())
        predicted = actor.commit(np.zeros(1, np.float32), predict=True)
    np.testing.assert_allclose(predicted, frames[0, 0].numpy(), atol=1e-4)


def test_warp_moves_the_picture_by_the_flow():
    torch.manual_seed(0)
    net = Network(ModelConfig(wm_target="warp"), action_dim=1)
    decoder = net.decoder
    _zero_last_layer(net)
    with torch.no_grad():  # a flow of +1 in x everywhere: each pixel comes from MAX_FLOW px to its right
        decoder.layers[-2].bias[0] = float(np.arctanh(1.0 / decoder.MAX_FLOW))
        frame = torch.zeros(1, 64, 64)
        frame[0, :, 40] = 1.0
        moved = decoder(torch.zeros(1, net.config.state_units), frame)
    assert int(moved[0, 10].argmax()) == 39  # the column at 40 now shows at 39


def test_mless_reconstructs_whatever_the_target():
    net = Network(ModelConfig(arch="mless", wm_target="delta"), action_dim=1)
    assert not net.predicts_change and net.decoder.target == "frame"


def test_prediction_quality_scores_the_copy_baseline_exactly():
    quality = PredictionQuality()
    frame, next_frame = np.zeros((64, 64)), np.full((64, 64), 0.5)
    quality.add(frame, next_frame, next_frame)
    quality.add(next_frame, next_frame, next_frame)
    losses = quality.losses()
    assert losses["wm_eval_loss"] == 0.0 and losses["copy_eval_loss"] == pytest.approx(0.125)


def test_the_world_model_learns_a_moving_dot_better_than_copying_it():
    """Only the last frames' motion tells where the dot goes next: beating the copy baseline means
    the LSTM has learned the dot's velocity."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    net = Network(ModelConfig(), action_dim=1)
    optimizer = torch.optim.Adam(net.world_model_parameters(), lr=2e-3)
    test = moving_dots(np.random.default_rng(99), 40, 11)
    no_actions = torch.zeros(40, 10, 1)
    copy = float(torch.mean((test[:, -2] - test[:, -1]) ** 2))
    with torch.no_grad():
        untrained = float(net.world_model_loss(test, no_actions))
    for _ in range(450):
        with net.training_precision():
            loss = net.world_model_loss(moving_dots(rng, 20, 11), torch.zeros(20, 10, 1))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        trained = float(net.world_model_loss(test, no_actions))
    assert untrained > 2 * copy
    assert trained < 0.95 * copy


def scrolling_texture(rng: np.random.Generator, batch: int, steps: int, side: int = 64) -> torch.Tensor:
    """(batch, steps, side, side): a blurred random texture sliding down the picture at a constant
    speed of 0.2-1.2 px a step, each sequence its own texture and speed: a camera moving over
    the ground, as car racing's does. New texture enters at the top."""
    import cv2

    frames = np.zeros((batch, steps, side, side), np.float32)
    for b in range(batch):
        ground = cv2.GaussianBlur(rng.random((side * 2, side), dtype=np.float32), (0, 0), 2.0)
        ground = (ground - ground.min()) / (np.ptp(ground) + 1e-6)
        speed = rng.uniform(0.2, 1.2)
        for t in range(steps):
            shift = np.float32([[1, 0, 0], [0, 1, t * speed - side]])
            frames[b, t] = cv2.warpAffine(ground, shift, (side, side), flags=cv2.INTER_LINEAR)
    return torch.as_tensor(frames)


def test_a_motion_decoder_starts_at_the_copy_and_learns_a_sliding_picture_better_than_copying_it():
    """Only the last frames tell how fast the picture slides: beating the copy baseline means the
    state has learned the speed, and the decoder the motion."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    net = Network(ModelConfig(wm_target="motion"), action_dim=1)
    test = scrolling_texture(np.random.default_rng(99), 24, 11)
    no_actions = torch.zeros(24, 10, 1)
    copy = float(torch.mean((test[:, -2] - test[:, -1]) ** 2))
    with torch.no_grad():
        untrained = float(net.world_model_loss(test, no_actions))
    assert untrained == pytest.approx(copy, rel=0.1)  # it starts (nearly) still
    optimizer = torch.optim.Adam(net.world_model_parameters(), lr=1e-3)
    train = scrolling_texture(rng, 200, 11)
    for k in range(150):
        rows = rng.choice(200, 20, replace=False)
        with net.training_precision():
            loss = net.world_model_loss(train[rows], torch.zeros(20, 10, 1), encoder_grad_steps=2)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        trained = float(net.world_model_loss(test, no_actions))
    assert trained < 0.5 * copy, (trained, copy)
