"""The step written once (studio.runtime.step): what an answer comes to, who drives, and the step
number every clock hands the rule."""

import numpy as np
import pytest
from helpers import filled_history, wait_until

from studio.core.config import SimulateConfig, WorldModelConfig, serve_config
from studio.core.methods import REGISTRY, method
from studio.learners.base import Correction
from studio.runtime import step as step_module
from studio.runtime.learner_thread import StepMessage
from studio.runtime.seed_run import SeedRun
from studio.runtime.session import TeachingSession
from studio.runtime.step import Driver, decide


def _decide(name, correction, taught=None):
    rng = np.random.default_rng(0)
    drives = method(name).drives
    driver = Driver(drives, mix_rng=rng, beta_decay=0.0) if drives == "mixture" else Driver(drives)
    return decide(
        step=7,
        agent_action=np.array([0.1, -0.2], np.float32),
        correction=correction,
        history=filled_history(4, 2),
        driver=driver,
        taught=taught,
    )


def test_who_drives_is_the_method_s():
    teacher = np.array([0.9, 0.5], np.float32)
    for name in REGISTRY:
        outcome = _decide(name, Correction(np.zeros(2, np.float32), teacher))
        expected = [0.1, -0.2] if method(name).drives == "agent" else [0.9, 0.5]  # DAgger at beta(0) = 1
        np.testing.assert_allclose(outcome.executed, expected)
        assert outcome.corrects and outcome.policy_step.step == 7
        np.testing.assert_array_equal(outcome.policy_step.teacher_action, teacher)


def test_an_answer_is_masked_to_the_stage_s_taught_dims():
    taught = np.array([True, False])
    outcome = _decide("dcoach", Correction(np.array([0.0, 1.0], np.float32)), taught=taught)
    np.testing.assert_array_equal(outcome.correction.h, [0.0, 0.0])
    assert not outcome.corrects  # a key of a dim this stage does not teach does nothing
    outcome = _decide("hg_dagger", Correction(np.zeros(2, np.float32), np.array([0.9, 0.9], np.float32)), taught=taught)
    np.testing.assert_allclose(outcome.executed, [0.9, -0.2])  # the untaught dim keeps the agent's (held) value


@pytest.fixture
def driven(monkeypatch):
    """Every (before, PolicyStep.step) pair the driver and decide() see."""
    seen = []
    original = step_module.decide

    def spy(**kwargs):
        outcome = original(**kwargs)
        seen.append(outcome.policy_step.step)
        return outcome

    calls = []
    call = Driver.__call__

    def spy_call(self, agent_action, teacher_action, before):
        calls.append(before)
        return call(self, agent_action, teacher_action, before)

    monkeypatch.setattr(Driver, "__call__", spy_call)
    return seen, calls, monkeypatch, spy


def test_every_clock_hands_the_rule_the_same_step_number(driven, tmp_path):
    """Simulate (and lockstep, which runs a SeedRun) and real time both go through decide(), and the
    driver reads the steps taken before the step: real time once handed it the step itself."""
    seen, calls, monkeypatch, spy = driven
    import studio.runtime.seed_run as seed_run
    import studio.runtime.session as session_module

    monkeypatch.setattr(seed_run, "decide", spy)
    monkeypatch.setattr(session_module, "decide", spy)
    config = SimulateConfig(
        env="pendulum",
        method="dagger",
        steps=12,
        seeds=(0,),
        episode_steps=20,
        eval_every=10_000,
        eval_episodes=1,
        world_model=WorldModelConfig(min_transitions=10_000),
    )
    run = SeedRun(config, 0)
    try:
        for _ in range(10):
            run.begin_step()
            run.finish_step(Correction(np.zeros(1, np.float32), np.ones(1, np.float32)))
    finally:
        run.close()
    assert seen[:5] and calls[: len(seen)] == [s - 1 for s in seen]
    seen.clear(), calls.clear()
    session = TeachingSession(serve_config(sessions_dir=str(tmp_path), episode_steps=20))
    try:
        assert wait_until(lambda: len(seen) >= 5, 20)
    finally:
        session.close()
    count = min(len(seen), len(calls))
    assert count >= 5 and calls[:count] == [s - 1 for s in seen[:count]]


def test_the_learner_thread_counts_what_it_is_sent():
    from studio.core.config import DCoachConfig, ImitationConfig, ModelConfig
    from studio.learners.base import PolicyStep
    from studio.model import Network
    from studio.runtime.learner_thread import LearnerThread

    network = Network(ModelConfig(), action_dim=1)
    thread = LearnerThread(
        network=network, method="dcoach", world_model=WorldModelConfig(), dcoach=DCoachConfig(), imitation=ImitationConfig(), seed=0
    )
    frames, actions, valid = filled_history(4, 1).snapshot()
    for step, h in ((1, 0.0), (2, 1.0), (3, -1.0)):
        thread.send(
            StepMessage(
                PolicyStep(frames, actions, valid, np.zeros(1, np.float32), np.array([h], np.float32), step),
                np.zeros(1, np.float32),
                np.zeros((64, 64), np.float32),
            )
        )
    thread.send(StepMessage(None, np.zeros(1, np.float32), np.zeros((64, 64), np.float32)))  # an evaluation step
    assert thread.sent_step == 3 and thread.corrections_sent == 2 and thread.inbox.qsize() == 4


def _answer_for(step: int) -> np.ndarray | None:
    """A recorded stream of answers: +1 on every third step, -1 on every seventh, silence elsewhere."""
    return np.array([1.0], np.float32) if step % 3 == 0 else np.array([-1.0], np.float32) if step % 7 == 0 else None


def _recorded(learner, into: list) -> None:
    update = learner.update

    def record(step):
        into.append(step)
        update(step)

    learner.update = record


def _simulated(serve) -> list:
    """The PolicySteps simulate's loop hands the learner for ``serve``'s run, answered by ``_answer_for``."""
    steps = []
    run = SeedRun(serve.simulate_config(), serve.seed)
    _recorded(run.learner, steps)
    try:
        while not run.done:
            run.begin_step()
            h = _answer_for(run.step)
            run.finish_step(Correction(h if h is not None else np.zeros(1, np.float32)))
    finally:
        run.close()
    return steps


def test_simulate_and_lockstep_give_the_same_policy_steps_for_one_answer_stream(tmp_path):
    """The same answers, one per step, through `studio simulate`'s loop and through a lockstep
    session answered over its channel: the same PolicyStep sequence (history, agent action, h)."""
    from studio.runtime.lockstep import LockstepSession

    serve = serve_config(
        sessions_dir=str(tmp_path),
        clock="lockstep",
        allow_scripted_teacher=True,
        steps=40,
        episode_steps=25,
        eval_every=10_000,
        eval_episodes=1,
        world_model=WorldModelConfig(updates_per_step=0.2, min_transitions=20),
    )
    simulate_steps, lockstep_steps = _simulated(serve), []
    session = LockstepSession(serve)
    _recorded(session.run.learner, lockstep_steps)

    def answer(message):
        if message["type"] == "step":
            h = _answer_for(message["step"])
            session.channel.answer(
                message["step"], client="teacher:stream:1", source="scripted", h=None if h is None else h.tolist(), t_client=1.0
            )

    try:
        session.teachers.join("teacher:stream:1", answer)
        assert session.wait(timeout=120)
    finally:
        session.close()
    assert len(simulate_steps) == len(lockstep_steps) == 40
    for ours, theirs in zip(simulate_steps, lockstep_steps):
        assert ours.step == theirs.step
        np.testing.assert_array_equal(ours.h, theirs.h)
        np.testing.assert_array_equal(ours.frames, theirs.frames)
        np.testing.assert_allclose(ours.agent_action, theirs.agent_action, rtol=0, atol=0)


def test_real_time_pairs_the_same_answer_stream_with_the_same_steps(tmp_path, monkeypatch):
    """The same answer stream through a real-time session (a teacher that answers each step as it is
    announced, as /ws/teacher does) gives the learner the same (step, h) sequence as simulate's loop:
    an answer lands on the step it names. The frames and actions differ by design (in real time the
    policy changes when the learner thread publishes), so only the pairing is compared."""
    from studio.runtime.learner_thread import LearnerThread

    serve = serve_config(
        sessions_dir=str(tmp_path),
        allow_scripted_teacher=True,
        steps=40,
        episode_steps=25,
        eval_every=10_000,
        eval_episodes=1,
        world_model=WorldModelConfig(updates_per_step=0.2, min_transitions=20),
    )
    simulate_steps = _simulated(serve)

    sent = []
    send = LearnerThread.send

    def record(self, message):
        if isinstance(message, StepMessage) and message.policy_step is not None:
            sent.append(message.policy_step)
        send(self, message)

    monkeypatch.setattr(LearnerThread, "send", record)
    session = TeachingSession(serve, start_running=False)

    def answer(message):
        if message["type"] == "step":
            h = _answer_for(message["step"])
            session.answer(
                message["step"], message, client="teacher:stream:1", source="scripted", h=h, action=None, t_client=1.0, erred=False
            )

    try:
        session.teachers.join("teacher:stream:1", answer)
        session.set_running(True)
        assert wait_until(lambda: len(sent) >= 40, 60)
    finally:
        session.close()
    assert [s.step for s in sent[:40]] == [s.step for s in simulate_steps] == list(range(1, 41))
    for ours, theirs in zip(simulate_steps, sent):
        np.testing.assert_array_equal(ours.h, theirs.h)


def test_a_person_s_press_says_how_late_it_is_and_a_scripted_answer_does_not(tmp_path, monkeypatch):
    """Real time: a key held in the page reaches the learner as PolicySteps that judge the step
    press_reaction seconds before (round(0.25 x 20) = 5 steps); a scripted teacher's answer names its
    own step (late None: the rule's reaction_steps)."""
    from studio.runtime.learner_thread import LearnerThread

    sent = []
    send = LearnerThread.send

    def record(self, message):
        if isinstance(message, StepMessage) and message.policy_step is not None and np.any(message.policy_step.h != 0):
            sent.append(message.policy_step)
        send(self, message)

    monkeypatch.setattr(LearnerThread, "send", record)
    serve = serve_config(
        sessions_dir=str(tmp_path), allow_scripted_teacher=True, press_reaction=0.25, world_model=WorldModelConfig(min_transitions=10_000)
    )
    session = TeachingSession(serve)

    def answer(message):
        if message["type"] == "step" and message["step"] % 2 == 0:
            h = np.array([1.0], np.float32)
            session.answer(message["step"], message, client="teacher:t:1", source="scripted", h=h, action=None, t_client=1.0, erred=False)

    try:
        session.channel.press(client="browser:tab", control="ArrowRight", source="keyboard", h=np.array([1.0], np.float32))
        assert wait_until(lambda: len(sent) >= 3, 20)
        session.channel.release(client="browser:tab", control="ArrowRight")
        pressed = len(sent)
        session.teachers.join("teacher:t:1", answer)
        assert wait_until(lambda: len(sent) >= pressed + 3, 20)
    finally:
        session.close()
    assert {s.late for s in sent[:3]} == {5}
    assert {s.late for s in sent[pressed + 1 : pressed + 3]} == {None}
