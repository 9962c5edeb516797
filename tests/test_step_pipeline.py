"""One step pipeline for both session clocks: a real-time and a lockstep session implement the same
Session protocol, record steps with the same fields and ``applied`` events with the same fields,
and read what a control means from one place."""

import json
import time

import numpy as np
from helpers import wait_until

from studio.core.config import WorldModelConfig, serve_config
from studio.runtime.feedback import Feedback
from studio.runtime.keys import Controls, interpret
from studio.runtime.lockstep import LockstepSession
from studio.runtime.protocol import LearnerView, Session
from studio.runtime.record import StepRecord
from studio.runtime.session import TeachingSession
from studio.sessions.recorder import read_steps


def _applied(folder):
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    return [e for e in events if e["type"] == "applied"]


def _realtime(tmp_path):
    """A short real-time session with a key held in its middle; closed."""
    session = TeachingSession(serve_config(sessions_dir=str(tmp_path / "realtime"), episode_steps=20))
    try:
        assert wait_until(lambda: session.step >= 3)
        session.channel.press(client="tab", control="ArrowRight", source="keyboard", h=np.array([1.0]), t_client=1.0)
        assert wait_until(lambda: session.step >= 10)
        session.channel.release(client="tab", control="ArrowRight")
        assert wait_until(lambda: session.step >= 14)
        assert isinstance(session, Session) and isinstance(session.learner, LearnerView)
    finally:
        session.close()
    return session


def _lockstep(tmp_path):
    """A 30-step lockstep session answered by a teacher that corrects every third step; finished."""
    config = serve_config(
        sessions_dir=str(tmp_path / "lockstep"),
        clock="lockstep",
        allow_scripted_teacher=True,
        steps=30,
        episode_steps=20,
        eval_every=10_000,
        eval_episodes=1,
        world_model=WorldModelConfig(updates_per_step=0.1, min_transitions=20),
    )
    session = LockstepSession(config)

    def answer(message):  # on the loop's thread, right after it announced the step
        if message["type"] == "step":
            step = message["step"]
            h = [1.0] if step % 3 == 0 else None
            session.channel.answer(step, client="teacher:bot:1", source="scripted", h=h, t_client=2.0)

    try:
        assert isinstance(session, Session) and isinstance(session.learner, LearnerView)
        session.teachers.join("teacher:bot:1", answer)
        assert session.wait(timeout=120)
    finally:
        session.close()
    return session


def test_both_clocks_record_the_same_step_and_applied_fields(tmp_path):
    realtime, lockstep = _realtime(tmp_path), _lockstep(tmp_path)
    steps = {name: read_steps(s.folder) for name, s in (("realtime", realtime), ("lockstep", lockstep))}
    assert set(steps["realtime"]) == set(steps["lockstep"]) == set(StepRecord._fields) - {"stage"}  # no stages here
    for column in StepRecord._fields[:-1]:
        assert steps["realtime"][column].dtype.kind == steps["lockstep"][column].dtype.kind, column
    assert steps["lockstep"]["step"].tolist() == list(range(1, 31))
    applied = {name: _applied(s.folder) for name, s in (("realtime", realtime), ("lockstep", lockstep))}
    assert applied["realtime"] and applied["lockstep"]
    fields = {name: {frozenset(e) for e in events} for name, events in applied.items()}
    assert len(fields["realtime"]) == 1 and fields["realtime"] == fields["lockstep"]
    assert "t_frame" in next(iter(fields["lockstep"]))
    # a lockstep teacher answers every step: its silences are no events, its corrections are, each one used
    assert [e["step"] for e in applied["lockstep"]] == list(range(3, 31, 3)) and all(e["used"] for e in applied["lockstep"])
    for session in (realtime, lockstep):
        metadata = json.loads((session.folder / "session.json").read_text())
        assert metadata["clock"] == session.config.clock and metadata["versions"]["numpy"] == np.__version__
    assert not realtime.finished.is_set() and lockstep.finished.is_set()


def test_a_session_s_controls_are_what_the_loop_interprets():
    controls = Controls("mountaincar", "dcoach", 1)
    assert controls.for_page() == {
        "keys": {c.key: c.label for c in controls.all},
        "buttons": {c.label: c.key for c in controls.all},
        "method": "dcoach",
    }
    right = controls.by_key["ArrowRight"]
    feedback = Feedback(
        source="keyboard",
        client="tab",
        control="ArrowRight",
        t_client=None,
        t_server=time.time(),
        **{"action": None, **right.feedback("dcoach")},
    )
    assert interpret(feedback, method="dcoach", action_dim=1).h.tolist() == [1.0]
    takeover = Controls("mountaincar", "hg_dagger", 1).by_key["ArrowLeft"]
    feedback = Feedback(
        source="keyboard",
        client="tab",
        control="ArrowLeft",
        t_client=None,
        t_server=time.time(),
        **{"h": None, **takeover.feedback("hg_dagger")},
    )
    correction = interpret(feedback, method="hg_dagger", action_dim=1)
    assert correction.action.tolist() == [-1.0] and not correction.h.any()
    assert interpret(feedback, method="dcoach", action_dim=1).action is None  # D-COACH reads only h
    assert interpret(None, method="hg_dagger", action_dim=1).action is None
