"""Undo in the page: a wrong key held for 2 s, then Backspace: those corrections leave the learner's
buffer, the policy is set back, the record marks them (and keeps them), and teaching goes on."""

import json
import time

from helpers import wait_until

from studio.sessions.catalog import read_events, withdrawn_steps
from studio.sessions.folder import read_columns


def _rule(session):
    return session.learner.learner  # the learning rule, read here only to check what it holds


def _events(session, kind):
    return [e for e in read_events(session.folder) if e.get("type") == kind]


def test_backspace_takes_back_the_last_seconds(make_server, open_page):
    server = make_server(episode_steps=400)
    page = open_page(server)
    session = server.session
    time.sleep(0.5)
    before = _rule(session).buffer.live
    page.keyboard.down("ArrowLeft")
    time.sleep(2.0)
    page.keyboard.up("ArrowLeft")
    page.keyboard.press("Backspace")  # at once: the last 3 s hold the whole 2 s hold
    assert wait_until(lambda: _events(session, "withdrawn"), 20), _events(session, "undo")
    assert not [s for s, h, _ in list(session.learner.received) if h[0] == -1.0]  # the learner's own log forgot them too
    time.sleep(1.5)  # the recorder writes steps within a second
    recorded = read_columns(session.folder, ("step", "h"))
    corrected = recorded["step"][recorded["h"][:, 0] == -1.0].tolist()
    assert len(corrected) >= 20  # the record keeps every step
    (undo,), (withdrawn,) = _events(session, "undo"), _events(session, "withdrawn")
    # the learner no longer holds them, and its policy went back to its weights from before them
    assert _rule(session).buffer.live == before and withdrawn["samples"] >= 20
    assert withdrawn["set_back_to"] is not None and withdrawn["set_back_to"] <= min(corrected)
    steps = _rule(session).buffer.steps[: len(_rule(session).buffer)]
    assert not set(steps[steps >= 0].tolist()) & set(corrected)
    # and marks them withdrawn
    assert set(corrected) <= withdrawn_steps(read_events(session.folder))
    assert undo["client"].startswith("browser:") and undo["to_step"] >= max(corrected)
    # and teaching goes on
    page.keyboard.down("ArrowRight")
    assert wait_until(lambda: _rule(session).buffer.live >= before + 5, 10)
    page.keyboard.up("ArrowRight")
    json.dumps(undo)  # the event is plain JSON
