"""Learning rests when the teacher is quiet (``--rest-after``): after that many steps without a
correction nothing changes the policy and no world-model iteration runs, in simulate and in serve's
learner thread alike; the next correction wakes it."""

import numpy as np
import pytest
import torch
from helpers import filled_history, policy_action

from studio.core.config import DCoachConfig, ImitationConfig, ModelConfig, SimulateConfig, TeacherConfig, WorldModelConfig
from studio.learners import PolicyStep
from studio.learners.factory import make_learner
from studio.model import Network

REST = 5


def _rule(method: str, rest_after: int):
    torch.manual_seed(0)
    net = Network(ModelConfig(), action_dim=1)
    learner = make_learner(
        method,
        network=net,
        dcoach=DCoachConfig(replay_start=2, replay_batch=4, replay_every=1, error_magnitude=0.3),
        imitation=ImitationConfig(replay_start=2, batch=4, updates_per_step=1.0, episode_end_iterations=3),
        history=4,
        rng=np.random.default_rng(0),
        rest_after=rest_after,
    )
    return net, learner, [filled_history(4, 1, seed=s) for s in range(4)]


def _step(learner, net, history, step, corrects):
    frames, actions, valid = history.snapshot()
    h = np.array([1.0 if corrects else 0.0], np.float32)
    teacher = np.array([0.8], np.float32) if corrects and learner.__class__.__name__ == "HGDAgger" else None
    learner.update(PolicyStep(frames, actions, valid, policy_action(net, history), h, step, teacher_action=teacher))


def _weights(net):
    return torch.cat([p.detach().flatten().clone() for p in net.policy.parameters()])


@pytest.mark.parametrize("method", ["dcoach", "bdcoach", "hg_dagger"])
def test_quiet_steps_change_nothing_once_resting_and_a_correction_wakes_it(method):
    net, learner, histories = _rule(method, REST)
    for step in range(1, 11):
        _step(learner, net, histories[step % 4], step, corrects=True)
    assert not learner.resting
    for step in range(11, 11 + REST):  # quiet, not resting yet: the replays go on
        _step(learner, net, histories[step % 4], step, corrects=False)
        learner.end_episode()
    assert learner.resting and learner.rested_steps == 1  # the REST-th quiet step is the first at rest
    frozen, updates = _weights(net), learner.updates
    for step in range(11 + REST, 60):
        _step(learner, net, histories[step % 4], step, corrects=False)
        learner.end_episode()  # HG-DAgger's episode-end fit rests too
    assert learner.updates == updates and torch.equal(_weights(net), frozen)
    assert learner.rested_steps == 1 + 60 - (11 + REST)
    _step(learner, net, histories[0], 60, corrects=True)  # the teacher is back
    assert not learner.resting and learner.updates > updates and not torch.equal(_weights(net), frozen)


def test_without_rest_the_quiet_replays_keep_moving_the_policy():
    """The control for the test above: the same quiet steps with rest_after 0 go on changing the weights."""
    net, learner, histories = _rule("dcoach", 0)
    for step in range(1, 11):
        _step(learner, net, histories[step % 4], step, corrects=True)
    for step in range(11, 40):
        _step(learner, net, histories[step % 4], step, corrects=False)
    before = _weights(net)
    for step in range(40, 60):
        _step(learner, net, histories[step % 4], step, corrects=False)
    assert not learner.resting and learner.rested_steps == 0 and not torch.equal(_weights(net), before)


def test_no_rest_before_the_first_correction():
    net, learner, histories = _rule("dcoach", REST)
    for step in range(1, 50):
        _step(learner, net, histories[step % 4], step, corrects=False)
    assert not learner.resting  # the world model learns from the start, whoever teaches later


def test_simulate_stops_the_world_model_while_the_teacher_is_quiet():
    from studio.runs.simulate import run_seed

    def run(rest_after):
        config = SimulateConfig(
            env="pendulum",
            steps=240,
            eval_every=240,
            eval_episodes=1,
            episode_steps=60,
            seeds=(0,),
            # the teacher's attention gone within a few dozen steps: 0.6 exp(-0.1 t)
            teacher=TeacherConfig(decay=0.1),
            world_model=WorldModelConfig(updates_per_step=0.5, min_transitions=20, rest_after=rest_after),
        )
        return run_seed(config, 0)

    rested, control = run(20), run(0)
    assert control["rested_steps"] == 0 and rested["rested_steps"] > 120
    # each rested step is one the world model did not train on (0.5 an iteration a step)
    assert rested["wm_updates"] <= control["wm_updates"] - 0.5 * rested["rested_steps"] + 8
    assert rested["feedback_steps"] == control["feedback_steps"] > 0  # the same teaching up to the rest


def test_serve_learner_thread_waits_while_resting():
    from studio.runtime.learner_thread import LearnerThread, StepMessage

    learner = LearnerThread(
        network=Network(ModelConfig(), 1),
        method="dcoach",
        world_model=WorldModelConfig(min_transitions=5, rest_after=3),
        dcoach=DCoachConfig(replay_start=1),
        imitation=ImitationConfig(),
        seed=0,
    )
    learner.trainer.buffer.start_episode(np.zeros((1, 64, 64), np.float32))
    frames = np.zeros((11, 64, 64), np.uint8)

    def step(n, h):
        policy_step = PolicyStep(
            frames, np.zeros((10, 1), np.float32), np.ones(10, np.float32), np.zeros(1, np.float32), np.full(1, h, np.float32), n
        )
        return StepMessage(policy_step, np.zeros(1, np.float32), np.random.default_rng(n).random((1, 64, 64)).astype(np.float32))

    learner._handle(step(1, 1.0))
    for n in range(2, 10):
        learner._handle(step(n, 0.0))
    assert learner.trainer.ready() and learner.learner.resting and not learner._can_train()
    assert learner.stats()["resting"] and learner.stats()["rested_steps"] == 6  # steps 4-9
    learner._handle(step(10, -1.0))
    assert not learner.learner.resting and learner._can_train()


def test_a_recorded_session_resumes_with_its_own_rest():
    """A session recorded with --rest-after 0 (left out of its dict, as every setting at its old value is)
    or before the setting existed resumes without resting; one recorded with a rest keeps it."""
    import dataclasses

    from studio.core.config import serve_config, serve_config_from_dict

    base = serve_config()
    assert base.world_model.rest_after == 600
    never = dataclasses.replace(base, world_model=dataclasses.replace(base.world_model, rest_after=0))
    assert "rest_after" not in never.to_dict()["world_model"]
    assert serve_config_from_dict(never.to_dict()).world_model.rest_after == 0
    assert serve_config_from_dict(base.to_dict()).world_model.rest_after == 600
