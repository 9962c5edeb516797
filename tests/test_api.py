"""The API server: status, and a browser key channel that bad messages cannot break."""

import json
import time
import urllib.request

import pytest
from helpers import free_port
from websockets.sync.client import connect

from studio.config import serve_config
from studio.serve import StudioServer


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    config = serve_config(sessions_dir=str(tmp_path_factory.mktemp("sessions")), episode_steps=50)
    with StudioServer(config, port=free_port(), api_port=free_port()) as running:
        yield running


def _socket(server, client="tab-test"):
    return connect(f"ws://127.0.0.1:{server.api_port}/ws/browser?client={client}", open_timeout=10)


def test_status_reports_the_session(server):
    status = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{server.api_port}/api/status", timeout=10).read())
    assert status["env"] == "pendulum" and status["method"] == "dcoach" and status["session"] == server.session.id


def test_the_browser_channel_sends_controls_and_applies_presses(server):
    with _socket(server) as ws:
        controls = json.loads(ws.recv(timeout=10))
        assert controls["type"] == "controls" and set(controls["keys"]) == {"ArrowLeft", "ArrowRight"}
        ws.send(json.dumps({"type": "press", "control": "ArrowRight", "t": 1.0}))
        ws.send(json.dumps({"type": "release", "control": "ArrowLeft"}))  # not held: harmless
        ws.send(json.dumps({"type": "press", "control": "ArrowRight"}))  # auto-repeat
        deadline = time.monotonic() + 5
        while not server.session.channel.held() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert server.session.channel.held() == ["browser:tab-test:ArrowRight"]
    # the connection closed: everything it held is released
    for _ in range(100):
        if not server.session.channel.held():
            break
        time.sleep(0.05)
    assert server.session.channel.held() == []


@pytest.mark.parametrize("message, complaint", [
    ("{not json", "not JSON"),
    ("[1, 2]", "JSON object"),
    (json.dumps({"type": "jump", "control": "ArrowRight"}), "type must be"),
    (json.dumps({"type": "press", "control": "Space"}), "unknown control"),
    (json.dumps({"type": "press", "control": 7}), "unknown control"),
    (json.dumps({"type": "press", "control": "ArrowRight", "t": "soon"}), "finite number"),
    ('{"type": "press", "control": "ArrowRight", "t": NaN}', "finite number"),
    (json.dumps({"type": "press", "control": "ArrowRight", "source": "telepathy"}), "source must be"),
    ("x" * 5000, "too long"),
])
def test_a_bad_message_gets_an_error_and_changes_nothing(server, message, complaint):
    with _socket(server, "tab-bad") as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "controls"
        step = server.session.step
        ws.send(message)
        reply = json.loads(ws.recv(timeout=10))
        assert reply["type"] == "error" and complaint in reply["message"]
        assert server.session.channel.held() == []
        assert server.session.step >= step  # still stepping


def test_a_bad_client_id_is_refused(server):
    with connect(f"ws://127.0.0.1:{server.api_port}/ws/browser?client=../x", open_timeout=10) as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "error"
