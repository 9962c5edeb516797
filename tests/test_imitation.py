"""HG-DAgger and DAgger: what a sample does to the policy, who drives, and their simulated teachers."""

import math

import numpy as np
import pytest
import torch
from helpers import filled_history, policy_action

from studio.core.config import ImitationConfig, ModelConfig, SimulateConfig, TeacherConfig, WorldModelConfig
from studio.envs import make_env
from studio.learners import DAgger, HGDAgger, PolicyStep
from studio.model import Network
from studio.runs.simulate import run_seed
from studio.runtime.evaluation import EVAL_SEED_BASE, episode_return
from studio.runtime.step import Driver
from studio.teachers import ORACLES, SimulatedTeacher


def _setup(rule=HGDAgger, **config):
    torch.manual_seed(0)
    net = Network(ModelConfig(), action_dim=2)
    learner = rule(network=net, config=ImitationConfig(**config), history=4, rng=np.random.default_rng(0))
    return net, learner, filled_history()


_action = policy_action


def _step(history, agent, teacher=None, step=1):
    frames, actions, valid = history.snapshot()
    return PolicyStep(frames, actions, valid, agent, np.zeros(2, np.float32), step, teacher)


def test_an_intervention_is_executed_aggregated_and_then_imitated():
    net, learner, history = _setup(replay_start=1, batch=4, episode_end_iterations=60)
    agent = _action(net, history)
    teacher = np.array([0.6, -0.4], np.float32)
    drive = Driver.of("hg_dagger", learner)
    np.testing.assert_array_equal(drive(agent, teacher, 0), teacher)  # the teacher drives
    np.testing.assert_array_equal(drive(agent, None, 0), agent)
    learner.update(_step(history, agent, teacher))
    assert len(learner.buffer) == 1 and learner.feedback_steps == 1
    np.testing.assert_allclose(learner.buffer.targets[0], teacher)
    np.testing.assert_allclose(_action(net, history), agent)  # the reference trains at episode ends only
    learner.end_episode()
    np.testing.assert_allclose(_action(net, history), teacher, atol=0.05)
    assert learner.updates == 60


def test_steps_without_intervention_teach_nothing():
    net, learner, history = _setup(replay_start=1, updates_per_step=1.0)
    agent = _action(net, history)
    for step in range(5):
        learner.update(_step(history, agent, None, step))
    learner.end_episode()
    assert len(learner.buffer) == 0 and learner.updates == 0 and learner.feedback_steps == 0
    np.testing.assert_allclose(_action(net, history), agent)


def test_updates_per_step_train_during_the_episode():
    net, learner, history = _setup(replay_start=1, updates_per_step=0.5, batch=2)
    agent = _action(net, history)
    for step in range(10):
        learner.update(_step(history, agent, np.array([1.0, 1.0], np.float32), step))
    assert learner.updates == 5


def test_labels_stay_in_the_normalised_action_space():
    """Pendulum's oracle commands up to +-2 N m; the label is the tanh output's +-1, never +-2."""
    env = make_env("pendulum")
    env.reset(seed=0)
    teacher = SimulatedTeacher(
        oracle=ORACLES["pendulum"], config=TeacherConfig(alpha=1.0, decay=0.0), rng=np.random.default_rng(0), method="dagger"
    )
    labels = []
    for t in range(40):
        correction = teacher.correct(env, np.zeros(1, np.float32), t)
        labels.append(correction.action)
        env.step(correction.action)
    labels = np.array(labels)
    assert np.all(np.abs(labels) <= 1.0) and np.max(np.abs(labels)) > 0.9  # it does push at full torque


def test_dagger_executes_the_teacher_with_a_decaying_probability():
    _, learner, _ = _setup(DAgger, beta_decay=1e-3)
    agent, teacher = np.zeros(2, np.float32), np.ones(2, np.float32)
    drive = Driver.of("dagger", learner)
    early = np.mean([drive(agent, teacher, 0)[0] == 1.0 for _ in range(2000)])
    late = np.mean([drive(agent, teacher, 1000)[0] == 1.0 for _ in range(2000)])
    assert early == 1.0
    assert late == pytest.approx(math.exp(-1.0), abs=0.04)


def test_simulated_teachers_per_method():
    env = make_env("pendulum")
    env.reset(seed=0)
    config = TeacherConfig(alpha=1.0, decay=0.0, takeover_threshold=0.2)
    hg = SimulatedTeacher(oracle=ORACLES["pendulum"], config=config, rng=np.random.default_rng(0), method="hg_dagger")
    wanted = hg.teacher_action(env)
    np.testing.assert_allclose(hg.correct(env, wanted - 0.5, 0).action, wanted)  # far off: it takes over
    assert hg.correct(env, wanted - 0.1, 1).action is None  # close enough: it lets the agent drive
    assert not np.any(hg.correct(env, wanted - 0.5, 2).h)  # it never gives D-COACH signs
    rare = SimulatedTeacher(
        oracle=ORACLES["pendulum"], config=TeacherConfig(alpha=0.5, decay=0.0), rng=np.random.default_rng(0), method="hg_dagger"
    )
    share = np.mean([rare.correct(env, wanted - 0.5, t).action is not None for t in range(2000)])
    assert share == pytest.approx(0.5, abs=0.04)
    dagger = SimulatedTeacher(
        oracle=ORACLES["pendulum"], config=TeacherConfig(alpha=0.1, decay=1.0), rng=np.random.default_rng(0), method="dagger"
    )
    assert all(dagger.correct(env, wanted, t).action is not None for t in range(20))  # every step, however late


def steady_oracle(env):
    """A teacher who always wants 70 % of the maximum torque to the right: learnable from any features."""
    return np.array([-1.4], dtype=np.float32)


@pytest.mark.parametrize("method", ["hg_dagger", "dagger"])
def test_short_runs_bring_the_agent_to_the_teacher(method):
    """End to end: once trained on the first episode, the agent does what the teacher wants, so
    HG-DAgger's teacher stops taking over; an agent that cannot learn keeps being taken over."""
    config = dict(
        env="pendulum",
        method=method,
        steps=150,
        eval_every=150,
        eval_episodes=1,
        episode_steps=50,
        oracle="test_imitation:steady_oracle",
        teacher=TeacherConfig(alpha=1.0, decay=0.0),
        world_model=WorldModelConfig(updates_per_step=0.0),
    )
    learning = run_seed(SimulateConfig(imitation=ImitationConfig(episode_end_iterations=40), **config), 0)
    frozen = run_seed(SimulateConfig(imitation=ImitationConfig(episode_end_iterations=40, learning_rate=1e-12), **config), 0)
    episodes = learning["episodes"]
    assert len(episodes) == 3 and learning["policy_updates"] == 3 * 40
    if method == "hg_dagger":
        assert episodes[0]["feedback_steps"] == 50  # the untrained agent is taken over on every step
        assert episodes[-1]["feedback_steps"] == 0
        assert all(e["feedback_steps"] == 50 for e in frozen["episodes"])
    else:
        assert all(e["feedback_steps"] == 50 for e in episodes)  # DAgger labels every step
    # evaluated alone, the trained agent acts like the teacher; the frozen one does not
    env = make_env("pendulum", episode_steps=50)
    steady = episode_return(env, EVAL_SEED_BASE, lambda _: env.normalize_action(steady_oracle(env)))
    learned, stuck = learning["curve"][-1]["returns"][0], frozen["curve"][-1]["returns"][0]
    assert abs(learned - steady) < 0.2 * abs(stuck - steady)


def test_the_references_adam_saturates_this_head_where_sgd_fits():
    """Why imitation uses SGD by default: Adam at the reference's 5e-4 throws the tanh output to
    +-1 on a label of (0.6, -0.4) within a few dozen updates, and it stays there."""
    for optimizer, learning_rate, fits in (("adam", 5e-4, False), ("sgd", 0.003, True)):
        net, learner, history = _setup(replay_start=1, batch=4, episode_end_iterations=60, optimizer=optimizer, learning_rate=learning_rate)
        teacher = np.array([0.6, -0.4], np.float32)
        learner.update(_step(history, _action(net, history), teacher))
        learner.end_episode()
        error = np.abs(_action(net, history) - teacher).max()
        assert (error < 0.05) == fits, (optimizer, error)


def test_the_preactivation_loss_pulls_a_saturated_output_back():
    """A head saturated on the wrong side (output -1 for a label of +0.6): the paper's action loss
    has no gradient left there, the preactivation loss does."""
    label = np.array([0.6, 0.6], np.float32)
    outputs = {}
    for loss in ("action", "preactivation"):
        net, learner, history = _setup(replay_start=1, batch=4, episode_end_iterations=200, optimizer="adam", learning_rate=1e-4, loss=loss)
        with torch.no_grad():
            net.policy.layers[-2].bias.fill_(-20.0)  # FC7: tanh(-20) = -1
        assert np.all(_action(net, history) < -0.999)
        learner.update(_step(history, _action(net, history), label))
        learner.end_episode()
        outputs[loss] = _action(net, history)
    assert np.all(outputs["action"] < -0.999)  # stuck
    np.testing.assert_allclose(outputs["preactivation"], label, atol=0.05)


def test_an_unknown_imitation_loss_is_refused():
    with pytest.raises(Exception, match="imitation-loss"):
        ImitationConfig(loss="hinge")


@pytest.mark.parametrize("loss", ["action", "preactivation"])
def test_the_fused_step_fits_each_imitation_loss_as_autograd_does(loss):
    nets = []
    for fused in (True, False):
        net, learner, history = _setup(loss=loss, replay_start=1)
        learner.fused = fused
        frames, actions, valid = history.snapshot()
        for step in range(6):
            learner.buffer.add(frames, actions, valid, np.array([0.99 if step % 2 else -0.4, 0.3], np.float32))
        learner.train(5)
        assert learner.updates == 5
        nets.append(net)
    for a, b in zip(nets[0].policy.parameters(), nets[1].policy.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
