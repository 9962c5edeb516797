"""The teacher websocket under abuse, in a lockstep session: every bad message gets an error
reply and changes nothing, the session keeps stepping, and it records exactly the valid answers."""

import json
import socket
import time
import urllib.request

import numpy as np
import pytest
from helpers import free_port, wait_until
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from studio.core.config import WorldModelConfig, serve_config
from studio.runs.serve import StudioServer
from studio.sessions.recorder import read_steps

TOKEN = "teacher-token-0123456789abcdef"


def _server(tmp_path, **values):
    values = {
        "world_model": WorldModelConfig(updates_per_step=0.1, min_transitions=20),
        "answer_timeout": 30.0,
        "episode_steps": 40,
        "eval_every": 10_000,
        "eval_episodes": 1,
        **values,
    }
    config = serve_config(sessions_dir=str(tmp_path / "sessions"), clock="lockstep", allow_scripted_teacher=True, **values)
    return StudioServer(config, api_port=free_port(), browser_ui=False)


def _recv(ws, kind, timeout=20.0):
    """The next message of type ``kind`` (others are skipped)."""
    deadline = time.monotonic() + timeout
    while True:
        message = json.loads(ws.recv(timeout=max(deadline - time.monotonic(), 0.01)))
        if message["type"] == kind:
            return message


def _recv_kinds(ws, kinds, timeout=20.0):
    """The first message of each type in ``kinds``, whatever order they come in (others are skipped)."""
    deadline = time.monotonic() + timeout
    got = {}
    while len(got) < len(kinds):
        message = json.loads(ws.recv(timeout=max(deadline - time.monotonic(), 0.01)))
        if message["type"] in kinds:
            got.setdefault(message["type"], message)
    return got


def _events(session):
    return [json.loads(line) for line in (session.folder / "events.jsonl").read_text().splitlines()]


BAD = [
    ("{not json", "not JSON"),
    ("[1, 2]", "JSON object"),
    ('"feedback"', "JSON object"),
    (json.dumps({"type": "jump", "step": 1}), "type must be"),
    (json.dumps({"type": 5, "step": 1}), "type must be"),
    (json.dumps({"type": "feedback", "step": "1", "h": [1]}), "step must be an integer"),
    (json.dumps({"type": "feedback", "step": 1.0, "h": [1]}), "step must be an integer"),
    (json.dumps({"type": "feedback", "step": True, "h": [1]}), "step must be an integer"),
    (json.dumps({"type": "feedback", "step": 1}), "h must be a list"),
    (json.dumps({"type": "feedback", "step": 1, "h": "up"}), "h must be a list"),
    (json.dumps({"type": "feedback", "step": 1, "h": [1, 0]}), "h must be a list of 1"),
    (json.dumps({"type": "feedback", "step": 1, "h": []}), "h must be a list of 1"),
    (json.dumps({"type": "feedback", "step": 1, "h": [2]}), "-1, 0 or 1"),
    (json.dumps({"type": "feedback", "step": 1, "h": [0.5]}), "-1, 0 or 1"),
    (json.dumps({"type": "feedback", "step": 1, "h": [True]}), "finite numbers"),
    (json.dumps({"type": "feedback", "step": 1, "h": ["1"]}), "finite numbers"),
    ('{"type": "feedback", "step": 1, "h": [NaN]}', "not allowed"),
    ('{"type": "feedback", "step": 1, "h": [Infinity]}', "not allowed"),
    ('{"type": "feedback", "step": 1, "h": [-Infinity]}', "not allowed"),
    ('{"type": "feedback", "step": 1, "h": [1e999]}', "finite numbers"),
    (json.dumps({"type": "feedback", "step": 1, "h": [1], "t": "now"}), "t must be"),
    (json.dumps({"type": "feedback", "step": 1, "h": [1], "erred": "yes"}), "erred must be"),
    (json.dumps({"type": "feedback", "step": 1, "h": [1], "erred": 1}), "erred must be"),
    (json.dumps({"type": "action", "step": 1, "action": [0.5]}), "answer with type 'feedback'"),
    (json.dumps({"type": "feedback", "step": 0, "h": [1]}), "does not await"),
    (json.dumps({"type": "feedback", "step": -5, "h": [1]}), "does not await"),
    (json.dumps({"type": "feedback", "step": 2, "h": [1]}), "in the future"),
    (json.dumps({"type": "feedback", "step": 10**12, "h": [1]}), "in the future"),
    ("x" * (2 << 20), "too long"),
]


def test_bad_teacher_messages_get_an_error_and_change_nothing(tmp_path):
    with _server(tmp_path) as server:
        session = server.session
        url = f"ws://127.0.0.1:{server.api_port}/ws/teacher?client=hammer"
        with connect(url, open_timeout=10, max_size=8 << 20) as ws:
            hello = _recv(ws, "hello")
            assert hello["env"] == "pendulum" and hello["method"] == "dcoach" and hello["clock"] == "lockstep"
            assert hello["action_dim"] == 1 and hello["state"] is True
            first = _recv(ws, "step")
            assert first["step"] == 1 and len(first["state"]) == 2 and len(first["agent_action"]) == 1
            for text, complaint in BAD:
                ws.send(text)
                error = _recv(ws, "error")
                assert complaint in error["message"], (text[:80], error)
            ws.send(b"\x00\x01binary")
            assert "text frames" in _recv(ws, "error")["message"]
            # nothing changed: the session still waits on step 1 and holds no answer
            assert session.step == 1 and not _applied(session)

            # valid answers move it on, one step each; a second answer to a step is refused
            sent = {}
            for step, h in ((1, [1]), (2, None), (3, [-1]), (4, [0]), (5, [1])):
                ws.send(json.dumps({"type": "feedback", "step": step, "h": h} if h is not None else {"type": "none", "step": step}))
                sent[step] = h
                ws.send(json.dumps({"type": "feedback", "step": step, "h": [-1]}))  # a duplicate
                # the next step's announcement and the duplicate's error race each other: take both, either order
                got = _recv_kinds(ws, ("error", "step"))
                assert "does not await" in got["error"]["message"]
                assert got["step"]["step"] == step + 1

            # 100 rapid connects and disconnects, some without reading a thing
            for k in range(100):
                raw = socket.create_connection(("127.0.0.1", server.api_port), timeout=5)
                if k % 2:
                    raw.sendall(
                        b"GET /ws/teacher?client=flash HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
                    )
                raw.close()
            for _ in range(10):
                with connect(f"ws://127.0.0.1:{server.api_port}/ws/teacher?client=flash", open_timeout=10) as flash:
                    flash.recv(timeout=10)

            # a teacher that stops reading while the session goes on answering with another
            stalled = socket.create_connection(("127.0.0.1", server.api_port), timeout=5)
            stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            stalled.sendall(
                b"GET /ws/teacher?client=stalled&obs=png HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\n"
                b"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
            )
            step = 6
            deadline = time.monotonic() + 120
            while step <= 400 and time.monotonic() < deadline:
                ws.send(json.dumps({"type": "none", "step": step}))
                assert _recv(ws, "step")["step"] == step + 1
                step += 1
            assert step == 401, "the session stopped stepping beside a teacher that does not read"
            stalled.close()
        assert wait_until(lambda: session.teachers.count() == 0)
    # the recorded session holds exactly the valid corrections
    applied = {e["step"]: e for e in _events(session) if e["type"] == "applied"}
    assert set(applied) == {1, 3, 5} and all(e["source"] == "scripted" for e in applied.values())
    steps = read_steps(session.folder)
    by_step = dict(zip(steps["step"].tolist(), steps["h"][:, 0].tolist()))
    assert {s: by_step[s] for s in (1, 2, 3, 4, 5)} == {1: 1.0, 2: 0.0, 3: -1.0, 4: 0.0, 5: 1.0}
    assert {s for s, src in zip(steps["step"].tolist(), steps["source"].tolist()) if src} == {1, 3, 5}
    assert len(steps["step"]) >= 400 and session.recorder.metadata["status"] == "complete"


def _applied(session):
    return [e for e in _events(session) if e["type"] == "applied"]


def test_lockstep_waits_for_a_teacher_and_times_out_without_an_answer(tmp_path):
    with _server(tmp_path, answer_timeout=0.3) as server:
        session = server.session
        time.sleep(0.5)
        assert session.step == 0 and session.waiting_for_teacher  # nobody connected: nothing steps
        with connect(f"ws://127.0.0.1:{server.api_port}/ws/teacher?client=mute", open_timeout=10) as ws:
            assert _recv(ws, "step")["step"] == 1
            assert _recv(ws, "step", timeout=5)["step"] == 2  # no answer: it went on after the timeout
        steps_then = session.step
        time.sleep(0.8)
        assert session.step == steps_then  # the teacher left: it waits again
        status = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{server.api_port}/api/status", timeout=10).read())
        assert status["clock"] == "lockstep" and status["waiting_for_teacher"] and status["teachers"] == []
        assert status["step"] == steps_then - 1  # the last step done; the next one waits for its answer
        assert [e["step"] for e in status["evaluations"]] == [0]
    assert any(e["type"] == "timeout" and e["step"] == 1 for e in _events(session))


def test_hg_dagger_answers_are_actions_in_the_unit_box(tmp_path):
    with _server(tmp_path, env="mountaincar", method="hg_dagger") as server:
        with connect(f"ws://127.0.0.1:{server.api_port}/ws/teacher?client=driver", open_timeout=10) as ws:
            _recv(ws, "step")
            for bad, complaint in (([1.5], "[-1, 1]"), ([0.1, 0.2], "list of 1"), (None, "list of 1")):
                ws.send(json.dumps({"type": "action", "step": 1, "action": bad}))
                assert complaint in _recv(ws, "error")["message"]
            ws.send(json.dumps({"type": "feedback", "step": 1, "h": [1]}))
            assert "answer with type 'action'" in _recv(ws, "error")["message"]
            ws.send(json.dumps({"type": "action", "step": 1, "action": [-0.75]}))
            assert _recv(ws, "step")["step"] == 2
        assert wait_until(lambda: server.session.learner.received)
        step, _, action = server.session.learner.received[0]
        assert step == 1 and action.tolist() == [-0.75]


def test_the_state_is_sent_only_to_sessions_that_allow_scripted_teachers(tmp_path):
    config = serve_config(sessions_dir=str(tmp_path / "sessions"), episode_steps=40)
    with StudioServer(config, api_port=free_port(), browser_ui=False) as server:  # real time, a human's session
        with connect(f"ws://127.0.0.1:{server.api_port}/ws/teacher?client=spy&obs=png", open_timeout=10) as ws:
            hello = _recv(ws, "hello")
            assert hello["state"] is False and hello["clock"] == "realtime"
            step = _recv(ws, "step")
            assert "state" not in step and step["obs_png"]
            episode = _recv(ws, "episode", timeout=30)
            assert episode["context"] is None
            # real time: an answer applies to the next step decided
            latest = _recv(ws, "step")["step"]
            ws.send(json.dumps({"type": "feedback", "step": latest, "h": [-1]}))
            assert wait_until(
                lambda: any(s >= latest for s, _, _ in server.session.learner.received)
            )  # this step, if still undecided, or the next
            ws.send(json.dumps({"type": "feedback", "step": latest - 50, "h": [1]}))
            assert "too old" in _recv(ws, "error")["message"]
        received = [(s, h.tolist()) for s, h, _ in server.session.learner.received]
        assert len(received) == 1 and received[0][1] == [-1.0]


def test_with_a_token_the_teacher_websocket_needs_it(tmp_path):
    config = serve_config(sessions_dir=str(tmp_path / "sessions"), clock="lockstep", allow_scripted_teacher=True, episode_steps=40)
    with StudioServer(config, api_port=free_port(), browser_ui=False, token=TOKEN) as server:
        with pytest.raises(InvalidStatus) as refused:
            with connect(f"ws://127.0.0.1:{server.api_port}/ws/teacher?client=x", open_timeout=10):
                pass
        assert refused.value.response.status_code == 401 and b"token" in refused.value.response.body
        with connect(f"ws://127.0.0.1:{server.api_port}/ws/teacher?client=x&token={TOKEN}", open_timeout=10) as ws:
            assert _recv(ws, "hello")["session"] == server.session.id
        assert server.session.step <= 1


def test_the_observation_png_decodes_to_the_input_frame(tmp_path):
    import base64

    import cv2

    with _server(tmp_path) as server:
        with connect(f"ws://127.0.0.1:{server.api_port}/ws/teacher?client=eyes&obs=png", open_timeout=10) as ws:
            step = _recv(ws, "step")
            image = cv2.imdecode(np.frombuffer(base64.b64decode(step["obs_png"]), np.uint8), cv2.IMREAD_GRAYSCALE)
            assert image.shape == (64, 64)
            np.testing.assert_allclose(image / 255.0, server.session.run.obs, atol=1 / 255 + 1e-6)
