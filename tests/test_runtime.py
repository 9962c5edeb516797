"""The serve runtime without a browser: hold/release semantics, HG-DAgger takeover, learner errors."""

import json
import os
import time

import numpy as np
import pytest

from studio.core.config import serve_config
from studio.core.errors import StudioError
from studio.runtime.feedback import FeedbackChannel
from studio.runtime.session import TeachingSession
from studio.sessions.recorder import read_steps


def test_a_hold_gives_feedback_every_step_until_release():
    channel = FeedbackChannel()
    assert channel.take(1) is None
    channel.press(client="a", control="ArrowRight", source="keyboard", h=[1.0], t_client=123.0)
    taken = [channel.take(step) for step in range(2, 6)]
    assert all(f is not None and f.h.tolist() == [1.0] and f.step == s for f, s in zip(taken, range(2, 6)))
    assert taken[0].t_client == 123.0 and taken[0].client == "a" and taken[0].source == "keyboard"
    channel.press(client="a", control="ArrowRight", source="keyboard", h=[1.0])  # auto-repeat: same hold
    channel.release(client="a", control="ArrowRight")
    assert channel.take(6) is None and channel.take(7) is None


def test_a_tap_shorter_than_a_step_still_counts_once():
    channel = FeedbackChannel()
    channel.press(client="a", control="ArrowLeft", source="keyboard", h=[-1.0])
    channel.release(client="a", control="ArrowLeft")
    assert channel.take(1).h.tolist() == [-1.0]
    assert channel.take(2) is None


def test_the_last_control_pressed_wins_and_a_closed_tab_releases_its_keys():
    channel = FeedbackChannel()
    channel.press(client="a", control="ArrowLeft", source="keyboard", h=[-1.0])
    channel.press(client="b", control="ArrowRight", source="button", h=[1.0])
    first = channel.take(1)
    assert first.h.tolist() == [1.0] and first.client == "b"
    channel.release_client("b")
    assert channel.take(2).client == "a"
    channel.release_client("a")
    assert channel.take(3) is None


def test_a_scripted_answer_applies_to_its_step_only():
    channel = FeedbackChannel()
    channel.expect(5)  # lockstep: step 5 waits on its answer
    assert channel.answer(5, client="bot", source="scripted", h=[1.0])
    assert channel.take(4) is None
    assert channel.take(5).source == "scripted"
    assert channel.take(6) is None


def _session(tmp_path, **values):
    values.setdefault("episode_steps", 40)
    return TeachingSession(serve_config(sessions_dir=str(tmp_path), **values))


def _wait(predicate, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        time.sleep(0.02)
    return predicate()


def test_hg_dagger_takeover_executes_and_aggregates_the_held_command(tmp_path):
    session = _session(tmp_path, method="hg_dagger")
    try:
        assert _wait(lambda: session.step >= 5)
        session.channel.press(client="t", control="ArrowLeft", source="keyboard", action=[-1.0])
        assert _wait(lambda: session.step >= 20)
        pressed_from = session.step
        time.sleep(0.5)
        session.channel.release(client="t", control="ArrowLeft")
        released_at = session.step
        time.sleep(0.4)
    finally:
        session.close()
    steps = read_steps(session.folder)
    held = (steps["step"] > pressed_from) & (steps["step"] <= released_at - 1)
    assert held.sum() >= 5
    np.testing.assert_array_equal(steps["executed_action"][held], -1.0)  # the teacher drives
    assert set(steps["source"][held]) == {"keyboard"}
    after = steps["step"] > released_at + 1
    np.testing.assert_allclose(steps["executed_action"][after], steps["agent_action"][after])  # handed back
    assert np.isnan(steps["teacher_action"][after]).all()
    assert session.learner.learner.buffer.total == len(session.learner.received) >= held.sum()  # aggregated
    assert np.all(session.learner.learner.buffer.targets[: session.learner.learner.buffer.total] == -1.0)


def test_a_learner_failure_shows_an_error_and_the_session_goes_on(tmp_path):
    session = _session(tmp_path)
    try:
        assert _wait(lambda: session.step >= 5)

        def broken(*_, **__):
            raise FloatingPointError("the world-model loss is nan")

        session.learner.trainer.ready = lambda *_: True
        session.learner.trainer.train = broken
        assert _wait(lambda: session.error is not None)
        at_error = session.step
        assert _wait(lambda: session.step >= at_error + 20)  # the control loop keeps stepping
    finally:
        session.close()
    assert "nan" in session.error
    meta = json.loads((session.folder / "session.json").read_text())
    assert meta["status"] == "complete"
    steps = read_steps(session.folder)
    assert steps["step"].tolist() == list(range(1, len(steps["step"]) + 1))  # nothing recorded is lost
    assert len(steps["step"]) >= at_error + 20


def test_evaluation_episodes_teach_nothing(tmp_path):
    session = _session(tmp_path, episode_steps=20)
    try:
        session.channel.press(client="t", control="ArrowRight", source="keyboard", h=[1.0])  # held throughout
        session.evaluate()
        assert _wait(lambda: any(e.evaluation for e in session.episodes), 10)
        time.sleep(0.3)
    finally:
        session.close()
    steps = read_steps(session.folder)
    evaluation = steps["eval"].astype(bool)
    assert evaluation.sum() == 20 and not np.any(steps["h"][evaluation])
    assert np.all(steps["h"][~evaluation][-3:] == 1.0)  # training resumed, the held key applies again
    received = {s for s, _, _ in session.learner.received}
    assert not received & set(steps["step"][evaluation].tolist())


def test_bad_serve_config_is_refused():
    from studio.core.errors import StudioError

    with pytest.raises(StudioError, match="DAgger"):
        serve_config(method="dagger")


def test_the_learner_publishes_a_correction_before_its_replays_and_writes_checkpoints_beside(tmp_path):
    from studio.core.config import DCoachConfig, ImitationConfig, ModelConfig, WorldModelConfig
    from studio.learners import PolicyStep
    from studio.model import Network
    from studio.model import files as checkpoint
    from studio.runtime.learner_thread import Checkpoint, EpisodeStart, LearnerThread, StepMessage

    published = []
    learner = LearnerThread(
        network=Network(ModelConfig(), 1),
        method="dcoach",
        world_model=WorldModelConfig(policy_share=1.0),  # no replay is declined
        dcoach=DCoachConfig(replay_start=1, replay_every=1),
        imitation=ImitationConfig(),
        seed=0,
        on_publish=lambda version, step, wall: published.append((step, learner.learner.updates)),
    )
    learner.learning.clear()  # policy updates only: the world model never runs
    frames = np.zeros((11, 64, 64), np.uint8)
    learner.inbox.put(EpisodeStart(np.zeros((1, 64, 64), np.float32)))
    for step in range(1, 4):
        policy_step = PolicyStep(
            frames, np.zeros((10, 1), np.float32), np.ones(10, np.float32), np.zeros(1, np.float32), np.ones(1, np.float32), step
        )
        learner.inbox.put(StepMessage(policy_step, np.zeros(1, np.float32), np.zeros((1, 64, 64), np.float32)))
        learner.sent_step = step
    learner.inbox.put(Checkpoint(tmp_path / "checkpoints"))
    learner.start()
    assert _wait(lambda: learner.handled_step == 3 and len(published) >= 3)
    learner.stop()
    # each correction's weights went out right after its own update (1, then 3 updates later: 2 replays between)
    assert [p for p in published if p[0] in (1, 2, 3)][:3] == [(1, 1), (2, 4), (3, 7)]
    saved = checkpoint.load(checkpoint.latest(tmp_path / "checkpoints"))  # written by the writer thread, on disk at stop
    assert saved["handled_step"] == 3 and saved["learner"].updates == 9
    assert learner.checkpoint_error is None


def test_a_correction_sent_during_a_world_model_iteration_is_learned_between_its_passes(tmp_path):
    from studio.core.config import DCoachConfig, ImitationConfig, ModelConfig, WorldModelConfig
    from studio.learners import PolicyStep
    from studio.model import Network
    from studio.runtime.learner_thread import Checkpoint, LearnerThread, StepMessage

    learner = LearnerThread(
        network=Network(ModelConfig(), 1),
        method="dcoach",
        world_model=WorldModelConfig(min_transitions=20),
        dcoach=DCoachConfig(),
        imitation=ImitationConfig(),
        seed=0,
    )
    frames = np.zeros((11, 64, 64), np.uint8)
    learner.trainer.buffer.start_episode(np.zeros((1, 64, 64), np.float32))
    for _ in range(30):
        learner.trainer.buffer.add(np.zeros(1, np.float32), np.random.default_rng(0).random((1, 64, 64)).astype(np.float32))
    moments = []
    real_handle = learner._handle

    def handle(message):
        moments.append((type(message).__name__, learner.trainer.iterations))
        real_handle(message)

    learner._handle = handle

    def correction(step):
        return StepMessage(
            PolicyStep(
                frames, np.zeros((10, 1), np.float32), np.ones(10, np.float32), np.zeros(1, np.float32), np.ones(1, np.float32), step
            ),
            np.zeros(1, np.float32),
            np.zeros((1, 64, 64), np.float32),
        )

    learner.inbox.put(correction(1))
    learner.inbox.put(Checkpoint(tmp_path / "checkpoints"))
    learner.corrections_sent = 1
    learner._train_world_model()
    # the correction was learned inside iteration 0 (before the optimiser's step counted it); what
    # came after it waits for the iteration's end
    assert moments == [("StepMessage", 0)] and learner.trainer.iterations == 1
    assert learner.corrections_handled == 1 and learner.learner.updates == 1 and learner.inbox.qsize() == 1
    learner._drain(block=False)
    # a checkpoint before a waiting correction is not written mid-iteration: it is held, the correction behind it waits
    learner.inbox.put(Checkpoint(tmp_path / "checkpoints"))
    learner.inbox.put(correction(2))
    learner.corrections_sent = 2
    learner._train_world_model()
    assert [name for name, _ in moments] == ["StepMessage", "Checkpoint"] and learner.corrections_handled == 1
    assert [type(m).__name__ for m in learner._held] == ["Checkpoint"]
    learner._drain(block=False)
    assert moments[2:] == [("Checkpoint", 2), ("StepMessage", 2)] and learner.corrections_handled == 2
    assert learner.seconds["world_model"] > 0 and learner.seconds["policy"] > 0


def test_each_episode_reports_the_world_models_prediction_error_beside_copying_the_frame(tmp_path):
    session = _session(tmp_path, episode_steps=20, hz=100)
    try:
        assert _wait(lambda: len(session.episodes) >= 1, 20)
    finally:
        session.close()
    quality = session.prediction_quality
    assert quality["episode"] >= 1 and quality["evaluation"] is False
    assert quality["copy_eval_loss"] > 0 and quality["mean_eval_loss"] > 0
    assert quality["wm_eval_loss"] > quality["copy_eval_loss"]  # an untrained model loses to "nothing moves"


def test_a_failed_checkpoint_is_reported_and_learning_goes_on(tmp_path):
    from studio.core.config import DCoachConfig, ImitationConfig, ModelConfig, WorldModelConfig
    from studio.model import Network
    from studio.runtime.learner_thread import Checkpoint, LearnerThread

    blocked = tmp_path / "not-a-folder"
    blocked.write_text("a file where the checkpoints should go")
    learner = LearnerThread(
        network=Network(ModelConfig(), 1),
        method="dcoach",
        world_model=WorldModelConfig(),
        dcoach=DCoachConfig(),
        imitation=ImitationConfig(),
        seed=0,
    )
    learner.inbox.put(Checkpoint(blocked / "checkpoints"))
    learner.start()
    assert _wait(lambda: learner.checkpoint_error is not None)
    assert "checkpoint failed" in learner.stats()["checkpoint_error"] and learner.error is None
    learner.inbox.put(Checkpoint(tmp_path / "checkpoints"))  # a good one clears it
    assert _wait(lambda: learner.checkpoint_error is None)
    learner.stop()


def _scheduler_of(session) -> int:
    return os.sched_getscheduler(session._thread.native_id)


@pytest.mark.skipif(not hasattr(os, "SCHED_FIFO"), reason="no POSIX real-time scheduling here")
def test_the_control_loop_takes_a_realtime_priority_where_permitted_and_says_what_it_got(tmp_path):
    session = _session(tmp_path)
    try:
        assert _wait(lambda: session.step >= 2)
        got, policy = session.loop_priority, _scheduler_of(session)
    finally:
        session.close()
    try:  # may this process use SCHED_FIFO at all? (root or CAP_SYS_NICE: yes; most users: no)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        permitted = True
    except OSError:
        permitted = False
    assert got == ("realtime" if permitted else "normal")
    assert policy == (os.SCHED_FIFO if permitted else os.SCHED_OTHER)
    events = [json.loads(line) for line in (session.folder / "events.jsonl").read_text().splitlines()]
    assert [e["got"] for e in events if e["type"] == "loop_priority"] == [got]

    normal = _session(tmp_path, loop_priority="normal")
    try:
        assert _wait(lambda: normal.step >= 2)
        assert normal.loop_priority == "normal" and _scheduler_of(normal) == os.SCHED_OTHER
    finally:
        normal.close()
    with pytest.raises(StudioError, match="loop-priority"):
        serve_config(loop_priority="fast")


def test_a_snapshot_is_the_learners_weights_and_shares_the_parts_that_did_not_change():
    import torch

    from studio.core.config import DCoachConfig, ImitationConfig, ModelConfig, WorldModelConfig
    from studio.learners import PolicyStep
    from studio.model import Network
    from studio.runtime.learner_thread import EpisodeStart, LearnerThread, StepMessage

    learner = LearnerThread(
        network=Network(ModelConfig(), 1),
        method="dcoach",
        world_model=WorldModelConfig(min_transitions=5),
        dcoach=DCoachConfig(replay_start=1),
        imitation=ImitationConfig(),
        seed=0,
    )
    rng = np.random.default_rng(0)
    learner._handle(EpisodeStart(rng.random((64, 64), dtype=np.float32)))

    def step(number, h):
        policy_step = PolicyStep(
            rng.integers(0, 255, (11, 64, 64), dtype=np.uint8),
            np.zeros((10, 1), np.float32),
            np.ones(10, np.float32),
            np.zeros(1, np.float32),
            np.array([h], np.float32),
            number,
        )
        learner._handle(StepMessage(policy_step, np.zeros(1, np.float32), rng.random((64, 64), dtype=np.float32)))

    def publish():
        learner._dirty = True
        learner._publish(force=True)
        version, state = learner.snapshot(0)
        for name, tensor in learner.network.state_dict().items():
            assert torch.equal(state[name], tensor) and state[name].data_ptr() != tensor.data_ptr(), name
        return state

    def shared(a, b):
        return {name for name in a if a[name] is b[name]}

    for number in range(1, 12):
        step(number, 0.0)
    first = publish()
    step(12, 1.0)  # a correction: only the policy changes
    after_policy = publish()
    policy = {name for name in first if name.startswith("policy.")}
    assert shared(first, after_policy) == set(first) - policy
    learner._train_world_model()  # an iteration: only the world model changes
    after_world_model = publish()
    assert shared(after_policy, after_world_model) == policy
