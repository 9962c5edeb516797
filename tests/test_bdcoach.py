"""BD-COACH: a teacher model learned from the corrections labels every replay against the policy as
it is now, so a wrong sign among right ones is outvoted and an old label does not go stale."""

import numpy as np
import pytest
import torch
from helpers import filled_history, policy_action

from studio.core.config import DCoachConfig, ModelConfig, SimulateConfig, serve_config
from studio.learners import PolicyStep
from studio.learners.bdcoach import BDCoach
from studio.learners.factory import make_learner
from studio.model import Network


def _setup(rule=BDCoach, **config):
    torch.manual_seed(0)
    net = Network(ModelConfig(), action_dim=1)
    values = dict(replay_start=4, replay_batch=4, replay_every=1000, error_magnitude=0.2, **config)
    learner = rule(network=net, config=DCoachConfig(**values), history=4, rng=np.random.default_rng(0))
    histories = [filled_history(4, 1, seed=s) for s in range(4)]
    return net, learner, histories


def _correct(learner, net, history, h, step):
    frames, actions, valid = history.snapshot()
    learner.update(PolicyStep(frames, actions, valid, policy_action(net, history), np.array([h], np.float32), step))


def test_the_teacher_model_learns_the_sign_and_the_replay_follows_it():
    net, learner, histories = _setup()
    before = [policy_action(net, h)[0] for h in histories]
    for step in range(1, 61):
        _correct(learner, net, histories[step % 4], 1.0, step)
    assert learner.teacher_updates > 40
    states = learner.states(np.arange(len(learner.buffer)))
    with torch.no_grad():
        said = learner.teacher(states, net.policy(states)).numpy()
    # the teacher said +1 everywhere: H learned that (near the policy's current actions too)
    assert np.all(said > 0.3), said.ravel()
    # every replay labelled its rows against the current policy: pi(s) + e * H(s, pi(s)), above pi(s)
    after = [policy_action(net, h)[0] for h in histories]
    assert all(a > b + 0.2 for a, b in zip(after, before)), (before, after)


def test_a_wrong_sign_among_right_ones_is_outvoted():
    """One correction in four points the wrong way (the 20 % mistakes of the robustness runs, made
    regular): the teacher model learns the majority's sign, and the policy goes that way."""
    net, learner, histories = _setup()
    history = histories[0]
    start = policy_action(net, history)[0]
    for step in range(1, 81):
        _correct(learner, net, history, -1.0 if step % 4 == 0 else 1.0, step)
    states = learner.states(np.arange(len(learner.buffer)))
    with torch.no_grad():
        said = learner.teacher(states, torch.from_numpy(learner.taken[: len(learner.buffer)])).numpy()
    assert 0.2 < float(said.mean()) < 0.9  # about E[h] = 0.5 for three right signs in four
    assert policy_action(net, history)[0] - start > 0.3


def test_bdcoach_is_a_method_of_every_command():
    assert SimulateConfig(method="bdcoach").method == "bdcoach"
    assert serve_config(method="bdcoach").method == "bdcoach"  # a person can teach it in the page
    net = Network(ModelConfig(), action_dim=1)
    learner = make_learner("bdcoach", network=net, dcoach=DCoachConfig(), imitation=None, history=4, rng=np.random.default_rng(0))
    assert isinstance(learner, BDCoach)


def test_a_checkpoint_keeps_the_teacher_model():
    import pickle

    net, learner, histories = _setup()
    for step in range(1, 20):
        _correct(learner, net, histories[step % 4], 1.0, step)
    restored = pickle.loads(pickle.dumps(learner))
    states = learner.states(np.arange(4))
    action = torch.zeros(4, 1)
    with torch.no_grad():
        np.testing.assert_allclose(restored.teacher(states, action).numpy(), learner.teacher(states, action).numpy())
    assert restored.teacher_updates == learner.teacher_updates
    np.testing.assert_array_equal(restored.signs_given, learner.signs_given)


@pytest.mark.parametrize("method", ["bdcoach"])
def test_simulate_runs_it_and_the_curve_repeats(method, tmp_path):
    from studio.core.config import WorldModelConfig
    from studio.runs.simulate import run_seed

    config = SimulateConfig(
        env="pendulum",
        method=method,
        steps=60,
        eval_every=30,
        eval_episodes=1,
        episode_steps=30,
        world_model=WorldModelConfig(updates_per_step=0.5, min_transitions=20),
        dcoach=DCoachConfig(replay_start=5),
    )
    first, second = run_seed(config, 0), run_seed(config, 0)
    assert [p["returns"] for p in first["curve"]] == [p["returns"] for p in second["curve"]]
    assert first["feedback_steps"] > 0
