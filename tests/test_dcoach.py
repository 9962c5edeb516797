"""The D-COACH rule: a correction moves the policy's action by the expected amount in h's direction."""

import numpy as np
import pytest
import torch
from helpers import filled_history, policy_action

from studio.core.config import DCoachConfig, ModelConfig
from studio.learners import DCoach, PolicyStep, corrected_action
from studio.model import Actor, Network


def test_label_is_the_action_moved_by_e_and_clipped():
    np.testing.assert_allclose(corrected_action(np.array([0.2, -0.5]), np.array([1, 0]), 0.5), [0.7, -0.5])
    np.testing.assert_allclose(corrected_action(np.array([0.8, -0.9]), np.array([1, -1]), 1.0), [1.0, -1.0])


def _setup(arch="full", **config):
    torch.manual_seed(0)
    net = Network(ModelConfig(arch=arch), action_dim=2)
    learner = DCoach(network=net, config=DCoachConfig(**config), history=4, rng=np.random.default_rng(0))
    return net, learner, filled_history()


_action = policy_action


def test_a_correction_moves_the_action_in_the_direction_of_h():
    net, learner, history = _setup()
    before = _action(net, history)
    frames, actions, valid = history.snapshot()
    h = np.array([1.0, -1.0], np.float32)
    learner.update(PolicyStep(frames, actions, valid, before, h, step=1))
    after = _action(net, history)
    moved = after - before
    assert moved[0] > 0.05 and moved[1] < -0.05
    # one SGD step (lr 0.003, the reference's Glorot init) moves a large part of the way to the label
    target = corrected_action(before, h, 1.0)
    assert np.all(np.abs(after - target) < np.abs(before - target))
    assert learner.feedback_steps == 1 and len(learner.buffer) == 1


def test_repeated_corrections_reach_the_label():
    net, learner, history = _setup(replay_start=1000, error_magnitude=0.3)
    start = _action(net, history)
    h = np.array([1.0, -1.0], np.float32)
    target = corrected_action(start, h, 0.3)
    frames, actions, valid = history.snapshot()
    for step in range(30):  # the same correction of the same action, again and again
        learner.update(PolicyStep(frames, actions, valid, start, h, step=step + 1))
    np.testing.assert_allclose(_action(net, history), target, atol=0.05)


def test_no_feedback_means_no_change_until_replay():
    net, learner, history = _setup()
    before = _action(net, history)
    frames, actions, valid = history.snapshot()
    learner.update(PolicyStep(frames, actions, valid, before, np.zeros(2, np.float32), step=10))
    np.testing.assert_allclose(_action(net, history), before)
    assert learner.updates == 0


def test_replay_recomputes_the_state_with_the_current_world_model():
    net, learner, history = _setup(replay_start=1)
    frames, actions, valid = history.snapshot()
    learner.update(PolicyStep(frames, actions, valid, _action(net, history), np.ones(2, np.float32), step=1))
    batch = learner.buffer.batch(np.array([0]))
    s_before = learner.policy_states(batch)
    with torch.no_grad():  # the world model changes (as its own trainer would change it)
        net.encoder.layers[0].weight.add_(0.1)
    assert not torch.allclose(learner.policy_states(batch), s_before)


def test_actor_sees_updates_immediately():
    net, learner, history = _setup()
    actor = Actor(net)
    obs = np.random.default_rng(3).random((64, 64)).astype(np.float32)
    a0 = actor.act(obs)
    frames, actions, valid = history.snapshot()
    learner.update(PolicyStep(frames, actions, valid, a0, np.ones(2, np.float32), step=1))
    actor.reset()
    assert not np.allclose(actor.act(obs), a0)


def test_cached_features_are_reused_until_the_world_model_moves_on():
    net, learner, history = _setup(replay_start=1)
    learner.feature_refresh = 3
    frames, actions, valid = history.snapshot()
    learner.update(PolicyStep(frames, actions, valid, _action(net, history), np.ones(2, np.float32), step=1))
    computed = learner.features_computed
    assert computed == 1  # the correction's own update computed its features; the replay reused them
    with torch.no_grad(), net.training_precision():  # the cache holds what the learner's precision computes
        fresh = learner.policy_states(learner.buffer.batch(np.array([0]))).float()
    torch.testing.assert_close(learner.states(np.array([0])), fresh)
    with torch.no_grad():
        net.encoder.layers[0].weight.add_(0.1)
    learner.world_model_version = 3  # three iterations later: still within feature_refresh
    learner.states(np.array([0]))
    assert learner.features_computed == computed
    learner.world_model_version = 4
    s = learner.states(np.array([0, 0]))  # stale: recomputed once for both rows, with today's weights
    assert learner.features_computed == computed + 1
    with torch.no_grad(), net.training_precision():
        torch.testing.assert_close(s[0], learner.policy_states(learner.buffer.batch(np.array([0])))[0].float())
    assert not torch.allclose(s[0], fresh[0])


def test_feature_refresh_zero_recomputes_after_any_change():
    net, learner, history = _setup(replay_start=1)
    frames, actions, valid = history.snapshot()
    learner.update(PolicyStep(frames, actions, valid, _action(net, history), np.ones(2, np.float32), step=1))
    before = learner.features_computed
    learner.states(np.array([0]))
    assert learner.features_computed == before  # nothing changed: the cache is exact
    learner.world_model_version += 1
    learner.states(np.array([0]))
    assert learner.features_computed == before + 1


def test_a_declined_replay_is_counted_and_the_correction_still_learns():
    net, learner, history = _setup(replay_start=1, replay_every=1)
    learner.may_replay = lambda: False
    frames, actions, valid = history.snapshot()
    before = _action(net, history)
    for step in range(1, 4):
        learner.update(PolicyStep(frames, actions, valid, before, np.ones(2, np.float32), step=step))
    assert learner.updates == 3  # each correction's own update
    assert learner.replays_dropped == 6  # the replay after each correction and the every-step one
    assert np.all(_action(net, history) > before)


def test_the_correction_is_announced_before_its_replays():
    net, learner, history = _setup(replay_start=1, replay_every=1)
    frames, actions, valid = history.snapshot()
    seen = []
    learner.on_correction_fitted = lambda: seen.append((learner.updates, _action(net, history)))
    before = _action(net, history)
    learner.update(PolicyStep(frames, actions, valid, before, np.ones(2, np.float32), step=1))
    ((updates, action),) = seen
    assert updates == 1 and np.all(action > before)  # the correction's own update is in the weights
    assert learner.updates == 3  # the replays came after it
    learner.update(PolicyStep(frames, actions, valid, before, np.zeros(2, np.float32), step=2))
    assert len(seen) == 1  # a step without feedback announces nothing


def test_the_fused_step_learns_what_autograd_learns():
    """D-COACH fits with ``PolicyHead.sgd_step`` (fewer passes over the weights); the same corrections
    and replays through autograd and torch's SGD end at the same policy."""
    runs = []
    for fused in (True, False):
        net, learner, history = _setup(replay_start=2, replay_batch=4)
        learner.fused = fused
        frames, actions, valid = history.snapshot()
        for step in range(12):
            h = np.array([1.0 if step % 3 else -1.0, 0.0 if step % 2 else 1.0], np.float32)
            learner.update(PolicyStep(frames, actions, valid, np.array([0.1 * (step % 4), -0.2], np.float32), h, step=step + 1))
        runs.append((net, learner.updates, learner.last_loss))
    (fused_net, fused_updates, fused_loss), (net, updates, loss) = runs
    assert fused_updates == updates > 12 and fused_loss == pytest.approx(loss, rel=1e-4)
    for a, b in zip(fused_net.policy.parameters(), net.policy.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


def _episode_steps(history, rng, count, first_step=1, start=True):
    """``count`` PolicySteps of one episode without feedback, each with its own random action."""
    if start:
        history.reset(rng.random((64, 64)).astype(np.float32))
    steps = []
    for i in range(count):
        frames, actions, valid = history.snapshot()
        steps.append(
            PolicyStep(frames, actions, valid, rng.uniform(-0.5, 0.5, 2).astype(np.float32), np.zeros(2, np.float32), step=first_step + i)
        )
        history.push(rng.uniform(-1, 1, 2).astype(np.float32), rng.random((64, 64)).astype(np.float32))
    return steps


def test_a_credited_correction_labels_the_uncorrected_steps_just_before_it():
    from studio.learners.buffers import History

    net, learner, _ = _setup(credit_steps=3, replay_start=1000)
    rng, history = np.random.default_rng(5), History(4, 2)
    steps = _episode_steps(history, rng, 6)
    for step in steps[:5]:
        learner.update(step)
    h = np.array([1.0, 0.0], np.float32)
    learner.update(steps[5]._replace(h=h))
    # the correction and the 2 steps before it, each its own action moved by e = 1
    assert len(learner.buffer) == 3 and learner.feedback_steps == 1
    for row, step in zip(range(3), steps[3:]):
        np.testing.assert_allclose(learner.buffer.targets[row], corrected_action(step.agent_action, h, 1.0))
        np.testing.assert_array_equal(learner.buffer.frames[row], step.frames)
    # a correction right after it labels only itself: the steps before were labelled already
    after = _episode_steps(history, rng, 1, first_step=7, start=False)[0]
    learner.update(after._replace(h=h))
    assert len(learner.buffer) == 4


def test_credit_stops_at_the_episode_start():
    from studio.learners.buffers import History

    net, learner, _ = _setup(credit_steps=4, replay_start=1000)
    rng, history = np.random.default_rng(6), History(4, 2)
    for step in _episode_steps(history, rng, 5):  # an episode that ends uncorrected
        learner.update(step)
    first = _episode_steps(history, rng, 2, first_step=6)  # the next episode's first two steps
    learner.update(first[0])
    learner.update(first[1]._replace(h=np.array([0.0, -1.0], np.float32)))
    assert len(learner.buffer) == 2  # the previous episode's steps are not labelled
    # one credit, the paper's rule: one sample per correction
    net, plain, _ = _setup(credit_steps=1, replay_start=1000)
    steps = _episode_steps(history, rng, 4)
    for step in steps[:3]:
        plain.update(step)
    plain.update(steps[3]._replace(h=np.array([1.0, 1.0], np.float32)))
    assert len(plain.buffer) == 1 and not plain.recent.maxlen


def test_credit_is_at_most_the_history():
    with pytest.raises(ValueError, match="--credit-steps must be >= 1"):
        DCoachConfig(credit_steps=0)
    from studio.learners.buffers import History

    net, learner, _ = _setup(credit_steps=50, replay_start=1000)  # the history holds 4 steps
    rng, history = np.random.default_rng(9), History(4, 2)
    steps = _episode_steps(history, rng, 12)
    for step in steps[:11]:
        learner.update(step)
    learner.update(steps[11]._replace(h=np.array([1.0, 0.0], np.float32)))
    assert len(learner.buffer) == 5


def test_adaptive_error_bisects_toward_the_teacher():
    from studio.learners.buffers import History

    net, learner, _ = _setup(adaptive_error=True, replay_start=1000)
    rng, history = np.random.default_rng(7), History(4, 2)
    steps = _episode_steps(history, rng, 8)
    right, left = np.array([1.0, 0.0], np.float32), np.array([-1.0, 0.0], np.float32)
    factors = []
    for step, h in zip(steps, (right, left, right, left, left, left, left, right)):
        learner.update(step._replace(h=h))
        label = learner.buffer.targets[len(learner.buffer) - 1]
        factors.append(round(float(abs(label[0] - step.agent_action[0])), 4))
        assert label[1] == step.agent_action[1]  # a dim without a correction keeps its action and its e
    # each reversal halves e (down to 1/8), each repeat doubles it (up to e = 1)
    assert factors == [1.0, 0.5, 0.25, 0.125, 0.25, 0.5, 1.0, 0.5]
    assert learner.scale[1] == 1.0


def test_adaptive_error_starts_again_after_a_silence_longer_than_the_history():
    from studio.learners.buffers import History

    net, learner, _ = _setup(adaptive_error=True, replay_start=1000)
    rng, history = np.random.default_rng(8), History(4, 2)
    steps = _episode_steps(history, rng, 12)
    right, left = np.array([1.0, 0.0], np.float32), np.array([-1.0, 0.0], np.float32)
    learner.update(steps[0]._replace(h=right))
    learner.update(steps[1]._replace(h=left))  # halved
    assert learner.scale[0] == 0.5
    learner.update(steps[11]._replace(h=left))  # 10 steps later, the history holds 4
    label = learner.buffer.targets[len(learner.buffer) - 1]
    np.testing.assert_allclose(label[0], max(-1.0, steps[11].agent_action[0] - 1.0))


def test_exact_labels_fit_the_teachers_action_and_the_agent_still_drives():
    """simulate's diagnostic --exact-labels: the teacher's action is the label on the corrected dims
    (a + e * h elsewhere); D-COACH never executes it."""
    from studio.core.config import SimulateConfig, TeacherConfig
    from studio.core.errors import StudioError
    from studio.envs import make_env
    from studio.teachers import ORACLES, SimulatedTeacher

    net, learner, history = _setup(replay_start=1000)
    frames, actions, valid = history.snapshot()
    agent, oracle = np.array([0.2, -0.3], np.float32), np.array([0.5, 0.9], np.float32)
    from studio.runtime.step import Driver

    assert np.array_equal(Driver.of("dcoach", learner)(agent, oracle, 0), agent)
    learner.update(PolicyStep(frames, actions, valid, agent, np.array([1.0, 0.0], np.float32), step=1, teacher_action=oracle))
    np.testing.assert_allclose(learner.buffer.targets[0], [0.5, -0.3])  # not 0.2 + e = 1.0
    learner.update(PolicyStep(frames, actions, valid, agent, np.array([1.0, 0.0], np.float32), step=2))
    np.testing.assert_allclose(learner.buffer.targets[1], [1.0, -0.3])  # without one: the paper's label

    env = make_env("pendulum")
    env.reset(seed=0)
    teacher = SimulatedTeacher(
        oracle=ORACLES["pendulum"], config=TeacherConfig(alpha=1.0, decay=0.0, exact_labels=True), rng=np.random.default_rng(0)
    )
    wanted = teacher.teacher_action(env)
    far = teacher.correct(env, wanted - 0.5, 0)
    assert far.h[0] == 1.0 and np.allclose(far.action, wanted)
    assert teacher.correct(env, wanted, 1).action is None  # no correction, no label
    with pytest.raises(StudioError, match="D-COACH diagnostic"):
        SimulateConfig(method="hg_dagger", teacher=TeacherConfig(exact_labels=True))


def _five_steps_corrected_at_the_last(reaction: int, late: int | None = None):
    """A D-COACH learner with ``reaction_steps`` fed five steps (action 0.1 x step), the fifth corrected
    (+1 on dim 0, saying it is ``late``); returns the learner and the steps."""
    from studio.learners.buffers import History

    net, learner, _ = _setup(replay_start=1000, error_magnitude=0.5, reaction_steps=reaction)
    rng = np.random.default_rng(3)
    history = History(4, 2)
    history.reset(rng.random((64, 64)).astype(np.float32))
    steps = []
    for step in range(1, 6):
        frames, actions, valid = history.snapshot()
        agent = np.array([0.1 * step, 0.0], np.float32)
        h = np.array([1.0, 0.0], np.float32) if step == 5 else np.zeros(2, np.float32)
        steps.append(PolicyStep(frames, actions, valid, agent, h, step, late=late if step == 5 else None))
        learner.update(steps[-1])
        history.push(agent, rng.random((64, 64)).astype(np.float32))
    return learner, steps


def test_a_late_correction_labels_the_step_it_judged():
    """reaction_steps 2: a correction arriving at step 5 labels step 3, in step 3's history, with step 3's
    action moved by e; without it, step 5 itself."""
    for reaction, judged in ((0, 5), (2, 3)):
        learner, steps = _five_steps_corrected_at_the_last(reaction)
        assert len(learner.buffer) == 1
        np.testing.assert_allclose(learner.buffer.targets[0], [0.1 * judged + 0.5, 0.0], rtol=1e-6)
        np.testing.assert_array_equal(learner.buffer.frames[0], steps[judged - 1].frames)
        assert learner.buffer.steps[0] == 5  # stored under the step it came on: an undo of the last seconds takes it


def test_a_press_that_says_how_late_it_is_labels_that_step_whatever_the_rule_s_setting():
    """PolicyStep.late (a person's press): late 3 at step 5 labels step 2, under a rule whose own
    reaction_steps is 0 (scripted answers) or 1; late 0 labels step 5; late None keeps the rule's."""
    for reaction, late, judged in ((0, 3, 2), (1, 3, 2), (1, 0, 5), (1, None, 4)):
        learner, steps = _five_steps_corrected_at_the_last(reaction, late)
        np.testing.assert_allclose(learner.buffer.targets[0], [0.1 * judged + 0.5, 0.0], rtol=1e-6)
        np.testing.assert_array_equal(learner.buffer.frames[0], steps[judged - 1].frames)


def test_a_later_setting_at_its_old_behaviour_leaves_the_config_s_dict_as_it_was():
    from studio.core.config import DCoachConfig, SimulateConfig

    assert "reaction_steps" not in SimulateConfig().to_dict()["dcoach"]  # sweep hashes of earlier runs stay
    assert SimulateConfig(dcoach=DCoachConfig(reaction_steps=6)).to_dict()["dcoach"]["reaction_steps"] == 6
