"""The network: shapes, the world model learns temporal structure, actor path = sequence path."""

import copy

import numpy as np
import pytest
import torch

from studio.core.config import ModelConfig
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


def test_the_encoder_learns_from_the_last_frames_only_and_the_rest_from_all():
    """--wm-encoder-grad-steps 2: the same loss, the same gradients for everything after the
    encoder, and the encoder's gradient as if the earlier frames' encodings were constants."""
    torch.manual_seed(3)
    net = Network(ModelConfig(), action_dim=1)
    frames, actions = torch.rand(6, 11, 64, 64), torch.rand(6, 10, 1) * 2 - 1

    def gradients(loss):
        net.zero_grad()
        loss.backward()
        return loss.item(), {name: p.grad.clone() for name, p in net.named_parameters() if p.grad is not None}

    loss_all, all_steps = gradients(net.world_model_loss(frames, actions, "last", 0))
    loss_two, two_steps = gradients(net.world_model_loss(frames, actions, "last", 2))
    z = net._encode_sequence(frames[:, :-1])
    z = torch.cat([z[:, :-2].detach(), z[:, -2:]], dim=1)  # the reference: early encodings as constants
    hs, _ = net._hidden_sequence(z, actions)
    _, reference = gradients(torch.mean((net.decoder(net.represent(z[:, -1], hs[:, -1]), frames[:, -2]) - frames[:, -1]) ** 2))
    assert loss_two == pytest.approx(loss_all, rel=1e-5)
    assert set(two_steps) == set(all_steps) == set(reference)
    for name, grad in two_steps.items():
        torch.testing.assert_close(grad, reference[name], atol=1e-6, rtol=1e-4)
        if not name.startswith("encoder."):
            torch.testing.assert_close(grad, all_steps[name], atol=1e-6, rtol=1e-4)
    encoder = [n for n in two_steps if n.startswith("encoder.")]
    differ = sum(float(torch.linalg.vector_norm(two_steps[n] - all_steps[n])) for n in encoder)
    assert differ > 1e-4 * sum(float(torch.linalg.vector_norm(all_steps[n])) for n in encoder)


def _learn_moving_dots(sequences: int, grad_steps: int, targets: int = 1) -> tuple[float, float]:
    """150 iterations on moving-dot sequences (each with 5 steps of history before its first
    prediction) from the same initial weights; the held-out loss (16 sequences) before and after."""
    test_frames = _moving_dot_batch(np.random.default_rng(99), 16, 7)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    net = Network(ModelConfig(), action_dim=1)
    optimizer = torch.optim.Adam(net.world_model_parameters(), lr=5e-4)
    with torch.no_grad():
        initial = net.world_model_loss(test_frames, torch.zeros(16, 6, 1)).item()
    for _ in range(150):
        frames = _moving_dot_batch(rng, sequences, 6 + targets)
        loss = net.world_model_loss(frames, torch.zeros(sequences, 5 + targets, 1), "last", grad_steps, targets=targets)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        return initial, net.world_model_loss(test_frames, torch.zeros(16, 6, 1)).item()


def test_with_the_encoder_learning_from_the_last_frame_a_moving_dot_is_learned_as_well():
    """Which way the dot moves shows only across frames. With the encoder's gradient from the last
    frame alone, 150 iterations lower the loss as far as with it from every frame (within 25 %)."""
    initial, every_frame = _learn_moving_dots(16, 0)
    _, last_frame = _learn_moving_dots(16, 1)
    assert last_frame < 0.5 * initial, (initial, last_frame)
    assert last_frame <= 1.25 * every_frame, (every_frame, last_frame)


@pytest.mark.parametrize(
    "config",
    [ModelConfig(), ModelConfig(wm_target="motion"), ModelConfig(recall_steps=3), ModelConfig(arch="mless")],
    ids=["frame", "motion", "recall", "mless"],
)
def test_each_of_a_sequences_predictions_is_the_papers_last_step_loss_of_a_shorter_sequence(config):
    """--wm-targets 2: the prediction at the second-to-last step sees exactly what the paper's
    last-step loss sees on the sequence one step shorter (the LSTM starts from zero at the same
    frame), so the loss is the mean of the two."""
    torch.manual_seed(4)
    net = Network(config, action_dim=1)
    frames, actions = torch.rand(5, 12, 64, 64), torch.rand(5, 11, 1) * 2 - 1
    with torch.no_grad():
        two = net.world_model_loss(frames, actions, "last", 2, targets=2).item()
        last = net.world_model_loss(frames, actions, "last", 2).item()
        shorter = net.world_model_loss(frames[:, :-1], actions[:, :-1], "last", 2).item()
        three = net.world_model_loss(frames, actions, "last", 2, targets=3).item()
        shortest = net.world_model_loss(frames[:, :-2], actions[:, :-2], "last", 2).item()
    assert two == pytest.approx((last + shorter) / 2, rel=1e-5)
    assert three == pytest.approx((last + shorter + shortest) / 3, rel=1e-5)
    assert abs(last - shorter) > 1e-6 * last  # the two predictions are of different frames
    with pytest.raises(ValueError, match="targets"):
        net.world_model_loss(frames, actions, "last", 2, targets=12)


def test_ten_sequences_with_two_predictions_learn_a_moving_dot_as_twenty_with_one_do():
    """The default iteration (10 sequences, each predicting its last 2 frames) against the paper's
    (20 sequences, the last frame), as many predictions each: within 30 % after 150 iterations."""
    initial, paper = _learn_moving_dots(20, 2)
    _, default = _learn_moving_dots(10, 2, targets=2)
    assert default < 0.5 * initial, (initial, default)
    assert default <= 1.3 * paper, (paper, default)


def _cell_loop_state(net, z, actions, valid):
    """The LSTM stepped cell by cell, the state held at zero through padding (the reference)."""
    inputs = torch.cat([net._action_input(actions), net.fc_obs(z)], dim=2)
    h = c = torch.zeros(z.shape[0], net.lstm.hidden_size)
    for t in range(z.shape[1]):
        h_new, c_new = net.lstm(inputs[:, t], (h, c))
        m = valid[:, t : t + 1]
        h, c = m * h_new + (1 - m) * h, m * c_new + (1 - m) * c
    return h


def test_the_fused_lstm_gives_the_cell_loops_numbers():
    torch.manual_seed(1)
    net = Network(ModelConfig(), action_dim=2)
    frames, actions = torch.rand(5, 11, 64, 64), torch.rand(5, 10, 2) * 2 - 1
    valid = torch.ones(5, 10)
    valid[0, :3] = 0  # episode started 3 steps into the history
    valid[1] = 0  # the episode's first step: no history
    valid[2, :9] = 0
    z = net._encode_sequence(frames)
    expected = net.represent(z[:, -1], _cell_loop_state(net, z[:, :-1], actions, valid))
    torch.testing.assert_close(net.policy_state(frames, actions, valid), expected, atol=1e-5, rtol=1e-5)
    # the world-model loss (no padding) through the same fused call
    hs, _ = net._hidden_sequence(z[:, :-1], actions)
    torch.testing.assert_close(hs[:, -1], _cell_loop_state(net, z[:, :-1], actions, torch.ones(5, 10)), atol=1e-5, rtol=1e-5)


def test_padding_anywhere_but_the_front_is_refused():
    net = Network(ModelConfig(), action_dim=1)
    valid = torch.ones(1, 10)
    valid[0, 5] = 0
    with pytest.raises(ValueError, match="front"):
        net.policy_state(torch.rand(1, 11, 64, 64), torch.zeros(1, 10, 1), valid)


@pytest.mark.skipif(not __import__("studio.model.network", fromlist=["x"]).bf16_is_fast(), reason="no native bfloat16 on this CPU")
def test_bf16_and_fp32_losses_and_gradients_agree():
    """bf16 autocast changes the numbers by well under 1 % of the loss and 5 % of the gradient:
    bfloat16 keeps 8 bits of mantissa, and the loss and reductions stay float32."""
    torch.manual_seed(2)
    net = Network(ModelConfig(precision="bf16"), action_dim=1)
    frames, actions = torch.rand(20, 11, 64, 64), torch.rand(20, 10, 1) * 2 - 1
    results = {}
    for precision in ("fp32", "bf16"):
        net.zero_grad()
        with __import__("studio.model.network", fromlist=["x"]).training_precision(precision):
            loss = net.world_model_loss(frames, actions, "last")
        loss.backward()
        grad = torch.cat([p.grad.flatten() for p in net.world_model_parameters() if p.grad is not None])
        results[precision] = (loss.item(), grad)
    (loss32, grad32), (loss16, grad16) = results["fp32"], results["bf16"]
    assert abs(loss16 - loss32) <= 0.01 * loss32
    assert torch.linalg.vector_norm(grad16 - grad32) <= 0.05 * torch.linalg.vector_norm(grad32)
    assert torch.nn.functional.cosine_similarity(grad16, grad32, dim=0) > 0.99


def test_bf16_training_learns_the_next_frame_as_fp32_does():
    """Sixty iterations on a moving square: bf16 lowers the loss as much as fp32 (within 20 %)."""
    from studio.core.config import WorldModelConfig
    from studio.learners.world_model import WorldModelTrainer

    finals = {}
    for precision in ("fp32", "bf16"):
        torch.manual_seed(0)
        net = Network(ModelConfig(precision=precision), action_dim=1)
        trainer = WorldModelTrainer(network=net, config=WorldModelConfig(min_transitions=20), rng=np.random.default_rng(0))
        obs = np.zeros((64, 64), np.float32)
        trainer.buffer.start_episode(obs)
        for t in range(300):
            frame = np.zeros((64, 64), np.float32)
            x = (3 * t) % 56
            frame[20:28, x : x + 8] = 1.0
            trainer.buffer.add(np.zeros(1, np.float32), frame)
        first = trainer.train(1)
        trainer.train(60)
        finals[precision] = (first, trainer.train(5))
    assert finals["bf16"][1] < 0.6 * finals["bf16"][0]
    assert finals["bf16"][1] <= 1.2 * finals["fp32"][1]


ITERATIONS = 200


def _flash_batch(rng, batch, steps, flash_at):
    """(batch, steps + 1, 64, 64): a dark picture, with a bright bar at a random column in frame ``flash_at`` only."""
    frames = np.full((batch, steps + 1, 64, 64), 0.25, np.float32)
    for row, x in enumerate(rng.integers(8, 56, size=batch)):
        frames[row, flash_at, :, x - 6 : x + 6] = 0.9
    return torch.from_numpy(frames)


def test_recall_keeps_a_bar_that_has_left_the_picture_and_the_next_frame_alone_does_not():
    from studio.model.network import Decoder

    steps, recall = 6, 4  # the bar is in frame 1 only; the current frame is 5, the recalled one 5 - 4 = 1
    with pytest.raises(ValueError, match="longer"):
        Network(ModelConfig(recall_steps=recall), action_dim=1).world_model_loss(
            _flash_batch(np.random.default_rng(0), 2, 4, 1), torch.zeros(2, 4, 1)
        )
    test_frames = _flash_batch(np.random.default_rng(99), 32, steps, 1)
    target = test_frames[:, 1]
    mean_error = torch.mean((target - target.mean(0)) ** 2).item()  # the best guess that remembers nothing
    errors = {}
    for k in (recall, 0):  # with the recall term, and the paper's loss (the next frame only)
        torch.manual_seed(0)
        rng = np.random.default_rng(0)
        net = Network(ModelConfig(recall_steps=k), action_dim=1)
        optimizer = torch.optim.Adam(net.world_model_parameters(), lr=5e-4)
        for _ in range(ITERATIONS):
            loss = net.world_model_loss(_flash_batch(rng, 16, steps, 1), torch.zeros(16, steps, 1))
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        if k == 0:  # what the paper's features remember: a recall decoder fitted on them, frozen
            net.recall = Decoder(net.config.state_units, "frame")
            head = torch.optim.Adam(net.recall.parameters(), lr=5e-4)
            for _ in range(ITERATIONS):
                frames = _flash_batch(rng, 16, steps, 1)
                with torch.no_grad():
                    state = _last_state(net, frames)
                loss = torch.mean((net.recall(state) - frames[:, 1]) ** 2)
                head.zero_grad()
                loss.backward()
                head.step()
        with torch.no_grad():
            errors[k] = torch.mean((net.recall(_last_state(net, test_frames)) - target) ** 2).item()
    assert errors[recall] < 0.5 * mean_error, (errors, mean_error)
    assert errors[0] > 0.8 * mean_error, (errors, mean_error)


def _last_state(net, frames):
    """The state representation at the last step of each sequence (no actions)."""
    z = net._encode_sequence(frames[:, :-1])
    hs, _ = net._hidden_sequence(z, torch.zeros(frames.shape[0], frames.shape[1] - 1, 1))
    return net.represent(z[:, -1], hs[:, -1])


@pytest.mark.parametrize("preactivation", [False, True])
@pytest.mark.parametrize("batch, action_dim", [(1, 1), (8, 2)])
def test_the_fused_sgd_step_is_autograd_and_torch_sgd(preactivation, batch, action_dim):
    from studio.model.network import PolicyHead

    torch.manual_seed(0)
    fused = PolicyHead(40, 30, action_dim)
    reference = copy.deepcopy(fused)
    optimizer = torch.optim.SGD(reference.parameters(), lr=0.05)
    generator = torch.Generator().manual_seed(1)
    for _ in range(5):
        state = torch.randn(batch, 40, generator=generator)
        target = torch.rand(batch, action_dim, generator=generator) * 1.6 - 0.8
        out = reference.preactivation(state) if preactivation else reference(state)
        loss = 0.5 * torch.mean((out - target) ** 2)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        assert fused.sgd_step(state, target, 0.05, preactivation=preactivation) == pytest.approx(loss.item(), rel=1e-5)
    for (name, a), b in zip(fused.named_parameters(), reference.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=name)
        assert a.grad is None  # no gradient is kept: nothing for a later autograd step to pick up
