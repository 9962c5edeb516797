"""The network: shapes, the world model learns temporal structure, actor path = sequence path."""

import numpy as np
import pytest
import torch

from studio.config import ModelConfig
from studio.model import Actor, Network


@pytest.fixture(params=["full", "mless", "dpl"])
def network(request):
    torch.manual_seed(0)
    return Network(ModelConfig(arch=request.param), action_dim=2)


def test_shapes(network):
    frames = torch.rand(3, 11, 64, 64)
    actions = torch.rand(3, 10, 2) * 2 - 1
    valid = torch.ones(3, 10)
    s = network.policy_state(frames, actions, valid)
    assert s.shape == (3, 1000)
    a = network.policy(s)
    assert a.shape == (3, 2) and torch.all(a.abs() <= 1)
    assert network.world_model_loss(frames, actions).shape == ()
    actor = Actor(network)
    action = actor.act(np.random.rand(64, 64).astype(np.float32))
    predicted = actor.commit(action, predict=True)
    assert action.shape == (2,) and predicted.shape == (64, 64)


def test_full_architecture_layer_sizes():
    net = Network(ModelConfig(), action_dim=1)
    assert net.lstm.hidden_size == 150 and net.lstm.input_size == 512
    assert net.fc_state[0].in_features == 150 + 256 and net.fc_state[0].out_features == 1000
    z = net.encoder(torch.rand(2, 64, 64))
    assert z.shape == (2, 256) and torch.all((z >= 0) & (z <= 1))  # sigmoid C3
    assert [m.out_channels for m in net.encoder.layers if isinstance(m, torch.nn.Conv2d)] == [16, 8, 4]


def test_policy_loss_never_reaches_the_world_model():
    torch.manual_seed(0)
    net = Network(ModelConfig(arch="full"), action_dim=1)
    with torch.no_grad():
        s = net.policy_state(torch.rand(2, 11, 64, 64), torch.rand(2, 10, 1), torch.ones(2, 10))
    net.policy(s).sum().backward()
    assert all(p.grad is None for p in net.world_model_parameters())
    assert all(p.grad is not None for p in net.policy.parameters())
    assert {id(p) for p in net.policy_parameters()} == {id(p) for p in net.policy.parameters()}


def test_dpl_policy_trains_the_encoder_and_lstm():
    net = Network(ModelConfig(arch="dpl"), action_dim=1)
    trained = {id(p) for p in net.policy_parameters()}
    assert id(net.encoder.layers[0].weight) in trained and id(net.lstm.weight_hh) in trained
    assert id(net.decoder.layers[0].weight) not in trained


def test_actor_one_step_path_equals_the_sequence_path():
    torch.manual_seed(0)
    net = Network(ModelConfig(), action_dim=1)
    frames = torch.rand(1, 8, 64, 64)
    actions = torch.rand(1, 7, 1) * 2 - 1
    actor = Actor(net)
    for t in range(7):
        actor.act(frames[0, t].numpy())
        actor.commit(actions[0, t].numpy())
    # what the policy acts on at step 7, computed both ways
    with torch.no_grad():
        z = net.encoder(frames[:, 7])
        s_actor = net.represent(z, actor.state.h)
        s_sequence = net.policy_state(frames, actions, torch.ones(1, 7))
    torch.testing.assert_close(s_actor, s_sequence, rtol=1e-5, atol=1e-5)
    # front padding (history from before the episode) is the same as no history at all
    padded_frames = torch.cat([torch.rand(1, 3, 64, 64), frames[:, :1]], dim=1)
    with torch.no_grad():
        s_padded = net.policy_state(padded_frames, torch.rand(1, 3, 1), torch.zeros(1, 3))
        s_fresh = net.represent(net.encoder(frames[:, 0]), net.initial_state(1).h)
    torch.testing.assert_close(s_padded, s_fresh, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("lstm_actions", [True, False])
def test_without_lstm_actions_the_features_ignore_the_executed_actions(lstm_actions):
    torch.manual_seed(0)
    net = Network(ModelConfig(lstm_actions=lstm_actions), action_dim=3)
    frames = torch.rand(1, 6, 64, 64)
    with torch.no_grad():
        left = net.policy_state(frames, -torch.ones(1, 5, 3), torch.ones(1, 5))
        right = net.policy_state(frames, torch.ones(1, 5, 3), torch.ones(1, 5))
        loss_left = net.world_model_loss(frames, -torch.ones(1, 5, 3))
        loss_right = net.world_model_loss(frames, torch.ones(1, 5, 3))
    differ = (left - right).abs().max().item()
    assert (differ > 1e-3) if lstm_actions else (differ == 0.0)
    assert (abs(loss_left - loss_right) > 0) == lstm_actions
    # the one-step path agrees: what the actor acts on after two different action histories
    seen = []
    for action in (-1.0, 1.0):
        actor = Actor(net)
        for t in range(5):
            actor.act(frames[0, t].numpy())
            actor.commit(np.full(3, action, np.float32))
        seen.append(actor.act(frames[0, 5].numpy()))
    assert (np.abs(seen[0] - seen[1]).max() > 0) == lstm_actions


def test_window_actor_sees_what_replayed_corrections_see():
    torch.manual_seed(0)
    net = Network(ModelConfig(), action_dim=1)
    rng = np.random.default_rng(0)
    frames = rng.random((7, 64, 64)).astype(np.float32)
    actions = rng.uniform(-1, 1, (6, 1)).astype(np.float32)
    actor = Actor(net, memory="window", window=3)
    for t in range(6):
        actor.act(frames[t])
        actor.commit(actions[t], predict=(t % 2 == 0))
    acted = actor.act(frames[6])
    with torch.no_grad():  # the last 3 transitions and the current frame, from a zero state
        s = net.policy_state(torch.from_numpy(frames[3:])[None], torch.from_numpy(actions[3:])[None], torch.ones(1, 3))
        expected = net.policy(s)[0].numpy()
    np.testing.assert_allclose(acted, expected, rtol=1e-5, atol=1e-6)
    actor.reset()  # a new episode: no history at all
    with torch.no_grad():
        fresh = net.policy(net.represent(net.encoder(torch.from_numpy(frames[:1])), net.initial_state(1).h))[0].numpy()
    np.testing.assert_allclose(actor.act(frames[0]), fresh, rtol=1e-5, atol=1e-6)


def _moving_dot_batch(rng: np.random.Generator, batch: int, steps: int) -> torch.Tensor:
    """A dot moving left or right at a constant speed; one frame alone does not show which way."""
    frames = np.zeros((batch, steps, 64, 64), dtype=np.float32)
    for b in range(batch):
        x, v = rng.integers(12, 52), rng.choice([-3, 3])
        for t in range(steps):
            col = int(np.clip(x + v * (t - steps // 2), 2, 61))
            frames[b, t, 28:36, col - 2 : col + 2] = 1.0
    return torch.from_numpy(frames)


def test_world_model_loss_falls_on_a_moving_dot():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    net = Network(ModelConfig(), action_dim=1)
    optimizer = torch.optim.Adam(net.world_model_parameters(), lr=5e-4)
    test_frames = _moving_dot_batch(np.random.default_rng(99), 16, 7)
    test_actions = torch.zeros(16, 6, 1)

    def loss_on_test() -> float:
        with torch.no_grad():
            return net.world_model_loss(test_frames, test_actions).item()

    initial = loss_on_test()
    for _ in range(150):
        frames = _moving_dot_batch(rng, 16, 7)
        loss = net.world_model_loss(frames, torch.zeros(16, 6, 1), "all")
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    final = loss_on_test()
    assert final < 0.5 * initial, (initial, final)
