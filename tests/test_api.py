"""The API server: status, and a browser key channel that bad messages cannot break."""

import contextlib
import json
import logging
import time
import urllib.request

import numpy as np
import pytest
from helpers import free_port
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from studio.api import create_app, validation
from studio.api.protocol import WS_MAX_BYTES
from studio.api.server import API_LOGGERS
from studio.core.config import serve_config
from studio.runs.serve import StudioServer


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    config = serve_config(sessions_dir=str(tmp_path_factory.mktemp("sessions")), episode_steps=50)
    with StudioServer(config, port=free_port(), api_port=free_port()) as running:
        yield running


def _socket(server, client="tab-test"):
    return connect(f"ws://127.0.0.1:{server.api_port}/ws/browser?client={client}&token={server.page_token}", open_timeout=10)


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


@pytest.mark.parametrize(
    "message, complaint",
    [
        ("{not json", "not JSON"),
        ("[1, 2]", "JSON object"),
        (json.dumps({"type": "jump", "control": "ArrowRight"}), "type must be"),
        (json.dumps({"type": "press", "control": "Space"}), "unknown control"),
        (json.dumps({"type": "press", "control": 7}), "unknown control"),
        (json.dumps({"type": "press", "control": "ArrowRight", "t": "soon"}), "finite number"),
        ('{"type": "press", "control": "ArrowRight", "t": NaN}', "finite number"),
        (json.dumps({"type": "press", "control": "ArrowRight", "source": "telepathy"}), "source must be"),
        ("x" * 5000, "too long"),
    ],
)
def test_a_bad_message_gets_an_error_and_changes_nothing(server, message, complaint):
    with _socket(server, "tab-bad") as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "controls"
        step = server.session.step
        ws.send(message)
        reply = json.loads(ws.recv(timeout=10))
        assert reply["type"] == "error" and complaint in reply["message"]
        assert server.session.channel.held() == []
        assert server.session.step >= step  # still stepping


@contextlib.contextmanager
def _server_log():
    """Every record the API's loggers (which do not propagate) and the root logger take meanwhile,
    formatted as the server would write them (a traceback included)."""
    lines: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record):
            lines.append(logging.Formatter("%(name)s %(levelname)s: %(message)s").format(record))

    keep = Keep(logging.DEBUG)
    loggers = [logging.getLogger(name) for name in (*API_LOGGERS, "")]
    for logger in loggers:
        logger.addHandler(keep)
    try:
        yield lines
    finally:
        for logger in loggers:
            logger.removeHandler(keep)


# frames neither websocket can use: each gets an error reply, and the connection goes on
JUNK = [
    b"\x00\x01binary",
    b"",
    b"\xff\xfe",
    "",
    "\u0000",
    "{",
    "[]",
    '"press"',
    "null",
    "1e999",
    "NaN",
    json.dumps({"type": None}),
    json.dumps({"type": [1]}),
    json.dumps({"type": {"a": 1}}),
    json.dumps({"type": "press", "control": [1]}),
    json.dumps({"type": "press", "control": {"k": 1}}),
    json.dumps({"type": "feedback", "step": [1], "h": [1]}),
    json.dumps({"type": "feedback", "step": 1, "h": {"0": 1}}),
    '{"type": "press", "control": "ArrowRight", "t": ' + "9" * 400 + "}",
    '{"type": "feedback", "step": 1, "h": [' + "9" * 400 + "]}",
    '{"type": "feedback", "step": 1, "h": [1], "t": ' + "9" * 400 + "}",
    '{"type": "press", "control": "ArrowRight", "source": ["keyboard"]}',
    "x" * 70_000,
]


def test_binary_frames_and_junk_get_error_replies_on_both_websockets_and_no_traceback(server, capfd):
    with _server_log() as logged:
        with _socket(server, "tab-binary") as ws:
            assert json.loads(ws.recv(timeout=10))["type"] == "controls"
            for frame in JUNK:
                ws.send(frame)
                reply = json.loads(ws.recv(timeout=10))
                assert reply["type"] == "error" and reply["message"], (frame[:80], reply)
            ws.send(json.dumps({"type": "press", "control": "ArrowRight"}))  # and the connection still works
            deadline = time.monotonic() + 5
            while not server.session.channel.held() and time.monotonic() < deadline:
                time.sleep(0.02)
            assert server.session.channel.held() == ["browser:tab-binary:ArrowRight"]
        with connect(f"ws://127.0.0.1:{server.api_port}/ws/teacher?client=junk", open_timeout=10) as ws:
            assert json.loads(ws.recv(timeout=10))["type"] == "hello"
            for frame in JUNK:
                ws.send(frame)
                while (reply := json.loads(ws.recv(timeout=10)))["type"] != "error":
                    pass  # step announcements come in between
                assert reply["message"], (frame[:80], reply)
            ws.send(json.dumps({"type": "action", "step": 1, "action": [0.5]}))  # and it still checks answers
            while (reply := json.loads(ws.recv(timeout=10)))["type"] != "error":
                pass
            assert "answer with type 'feedback'" in reply["message"]
            assert any(c.startswith("teacher:junk:") for c in server.session.teachers.clients())
        # what the websocket itself refuses (past its size limit; a text frame that is not UTF-8) closes it
        for path in (f"/ws/browser?client=tab-huge&token={server.page_token}", "/ws/teacher?client=huge"):
            for frame, text, code in (("x" * (WS_MAX_BYTES + 1), True, 1009), (b"\xff\xfe", True, 1007)):
                with connect(f"ws://127.0.0.1:{server.api_port}{path}", open_timeout=10, max_size=None) as ws:
                    ws.recv(timeout=10)
                    ws.send(frame, text=text)
                    with pytest.raises(ConnectionClosed) as closed:
                        while True:
                            ws.recv(timeout=10)
                    assert closed.value.rcvd is None or closed.value.rcvd.code == code, (path, code, closed.value)
        time.sleep(0.5)
    text = "\n".join(logged)
    assert "Traceback" not in text and "Exception in ASGI" not in text, text[-2000:]
    err = capfd.readouterr().err
    assert "Traceback" not in err and "KeyError" not in err, err[-2000:]


def test_every_message_check_refuses_junk_with_a_bad_message_only():
    for frame in JUNK:
        text = frame if isinstance(frame, str) else None
        checks = (
            [lambda: validation.frame_text({"type": "websocket.receive", "bytes": frame})]
            if text is None
            else [
                lambda: validation.teacher_answer(text, method="dcoach", action_dim=1),
                lambda: validation.browser_message(text, controls={"ArrowLeft": None, "ArrowRight": None}),
            ]
        )
        for check in checks:
            with pytest.raises(validation.BadMessage):
                check()
    answer = validation.teacher_answer(
        '{"type": "feedback", "step": 3, "h": [-1, 1], "t": 5, "erred": true}', method="dcoach", action_dim=2
    )
    assert answer.kind == "feedback" and answer.step == 3 and answer.h.tolist() == [-1.0, 1.0] and answer.erred
    press = validation.browser_message('{"type": "press", "control": "ArrowLeft"}', controls={"ArrowLeft": None})
    assert press == ("press", "ArrowLeft", "keyboard", None)


def test_the_openapi_description_lists_every_path_and_the_websockets():
    spec = create_app(object()).openapi()
    assert set(spec["paths"]) == {
        "/api/status",
        "/api/study",
        "/api/study/answer",
        "/api/study/pause",
        "/api/sessions",
        "/api/sessions/{session_id}",
        "/api/sessions/{session_id}/files/{name}",
    }
    description = spec["info"]["description"]
    for part in (
        "/ws/teacher",
        "/ws/browser",
        "/ws/frames",
        '"type": "feedback"',
        '"type": "action"',
        '"type": "none"',
        "hello",
        "episode",
        "evaluation",
        '"type": "controls"',
        '"type": "press"|"release"',
        "erred",
        "--token",
    ):
        assert part in description, part


def test_the_frames_socket_streams_each_steps_frames_newest_first(server):
    """/ws/frames sends one binary packet per step: the scene as JPEG, the input and the prediction as
    the network's own gray pixels; steps only go forward."""
    from studio.ui.frames import decode_frames

    with connect(f"ws://127.0.0.1:{server.api_port}/ws/frames?token={server.page_token}", open_timeout=10) as ws:
        steps = []
        for _ in range(8):
            packet = ws.recv(timeout=10)
            assert isinstance(packet, bytes)
            header, images = decode_frames(packet)
            steps.append(header["step"])
            assert images["scene"].ndim == 3 and images["scene"].shape[2] == 3 and max(images["scene"].shape[:2]) == 256
            assert images["input"].shape == (64, 64) and images["input"].dtype == np.uint8
            if "predicted" in images:
                assert images["predicted"].shape == (64, 64)
        ws.send("anything")  # ignored: the socket goes on
        assert decode_frames(ws.recv(timeout=10))[0]["step"] > steps[-1]
    assert steps == sorted(steps) and len(set(steps)) == len(steps) and steps[-1] > steps[0]


def test_frames_encode_and_decode_exactly_and_the_hub_keeps_only_the_newest():
    import asyncio

    from studio.envs import to_uint8
    from studio.ui.frames import FrameHub, decode_frames, encode_frames

    rng = np.random.default_rng(0)
    obs = rng.random((64, 64), np.float32)
    scene = np.full((120, 256, 3), (200, 40, 10), np.uint8)
    header, images = decode_frames(encode_frames(7, scene, obs, None))
    assert header["step"] == 7 and [p["slot"] for p in header["parts"]] == ["scene", "input"]
    np.testing.assert_array_equal(images["input"], to_uint8(obs))
    assert images["scene"].shape == scene.shape and np.abs(images["scene"].astype(int) - scene).max() < 8
    assert "status" not in header
    assert decode_frames(encode_frames(8, scene, obs, obs, status="total steps 8 \u00b7 x"))[0]["status"] == "total steps 8 \u00b7 x"

    hub = FrameHub()

    async def scenario():
        assert await hub.next(0, timeout=0.05) is None  # nothing yet
        waiting = asyncio.ensure_future(hub.next(0, timeout=5))
        await asyncio.sleep(0.01)
        await asyncio.to_thread(hub.publish, b"one")  # from another thread, as the UI publisher does
        assert await waiting == (1, b"one")
        hub.publish(b"two")
        hub.publish(b"three")
        assert await hub.next(1, timeout=1) == (3, b"three")  # a slow reader skips to the newest

    # a loop of its own in a thread of its own: a browser test's Playwright may hold this thread's
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as pool:
        pool.submit(lambda: asyncio.run(scenario())).result(timeout=30)


def test_a_server_without_the_browser_ui_says_it_has_no_frames(tmp_path):
    config = serve_config(sessions_dir=str(tmp_path / "sessions"), episode_steps=50)
    with StudioServer(config, port=free_port(), api_port=free_port(), browser_ui=False) as headless:
        with connect(f"ws://127.0.0.1:{headless.api_port}/ws/frames", open_timeout=10) as ws:
            assert "no browser UI" in json.loads(ws.recv(timeout=10))["message"]
            with pytest.raises(ConnectionClosed) as closed:
                ws.recv(timeout=10)
            assert closed.value.rcvd.code == 1003


def test_a_bad_client_id_is_refused(server):
    with connect(f"ws://127.0.0.1:{server.api_port}/ws/browser?client=../x&token={server.page_token}", open_timeout=10) as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "error"


def _get(server, path: str) -> tuple[int, bytes]:
    """A raw GET, the path sent exactly as written (no client-side normalisation of '..' or '%2F')."""
    import http.client

    connection = http.client.HTTPConnection("127.0.0.1", server.api_port, timeout=10)
    try:
        connection.putrequest("GET", path, skip_accept_encoding=True)
        connection.endheaders()
        response = connection.getresponse()
        return response.status, response.read()
    finally:
        connection.close()


def test_sessions_are_listed_described_and_downloadable(server):
    session = server.session
    status, body = _get(server, "/api/sessions")
    assert status == 200
    rows = json.loads(body)
    row = next(r for r in rows if r["id"] == session.id)
    assert row["env"] == "pendulum" and row["method"] == "dcoach" and row["status"] == "running"
    status, body = _get(server, f"/api/sessions/{session.id}")
    detail = json.loads(body)
    assert status == 200 and detail["metadata"]["id"] == session.id and "session.json" in detail["files"]
    status, body = _get(server, f"/api/sessions/{session.id}/files/session.json")
    assert status == 200 and json.loads(body)["id"] == session.id
    assert body == (session.folder / "session.json").read_bytes()


@pytest.mark.parametrize(
    "path",
    [
        "/api/sessions/..%2F..%2Fetc/files/passwd",
        "/api/sessions/{id}/files/..%2Fsession.json",
        "/api/sessions/{id}/files/../../secret.txt",
        "/api/sessions/{id}/files/%2Fetc%2Fpasswd",
        "/api/sessions/{id}/files//etc/passwd",
        "/api/sessions/{id}/files/steps/..%2F..%2Fsecret.txt",
        "/api/sessions/{id}/files/..%5Csecret.txt",
        "/api/sessions/{id}/files/link.txt",
        "/api/sessions/no-such-session",
        "/api/sessions/{id}/files/missing.csv",
    ],
)
def test_downloads_cannot_escape_the_session_folder(server, path):
    sessions = server.session.folder.parent
    (sessions.parent / "secret.txt").write_text("TOP-SECRET-CONTENT")
    link = server.session.folder / "link.txt"
    if not link.exists():
        link.symlink_to(sessions.parent / "secret.txt")
    status, body = _get(server, path.replace("{id}", server.session.id))
    assert status in (400, 404), (path, status)
    assert b"TOP-SECRET-CONTENT" not in body and b"root:" not in body
    detail = json.loads(body)["detail"]
    assert isinstance(detail, str) and detail


def test_an_unreadable_session_is_listed_with_its_reason(server):
    broken = server.session.folder.parent / "20990101-000000-pendulum-dcoach-bad0"
    broken.mkdir(exist_ok=True)
    (broken / "session.json").write_text("{ not json")
    rows = json.loads(_get(server, "/api/sessions")[1])
    row = next(r for r in rows if r["id"] == broken.name)
    assert row["status"] == "unreadable" and "cannot be read" in row["error"]
    status, body = _get(server, f"/api/sessions/{broken.name}")
    assert status == 400 and "cannot be read" in json.loads(body)["detail"]


TOKEN = "test-token-0123456789abcdef"


@pytest.fixture(scope="module")
def guarded(tmp_path_factory):
    config = serve_config(sessions_dir=str(tmp_path_factory.mktemp("guarded")), episode_steps=50)
    with StudioServer(config, port=free_port(), api_port=free_port(), token=TOKEN) as running:
        yield running


@pytest.mark.parametrize("path", ["/api/status", "/api/sessions", "/openapi.json"])
def test_with_a_token_every_request_must_present_it(guarded, path):
    import http.client

    def get(headers):
        connection = http.client.HTTPConnection("127.0.0.1", guarded.api_port, timeout=10)
        try:
            connection.request("GET", path, headers=headers)
            response = connection.getresponse()
            return response.status, response.read()
        finally:
            connection.close()

    assert get({})[0] == 401
    assert get({"Authorization": "Bearer wrong-token-0123456789"})[0] == 401
    status, body = get({"Authorization": f"Bearer {TOKEN}"})
    assert status == 200 and body
    assert _get(guarded, f"{path}?token={TOKEN}")[0] == 200
    assert _get(guarded, f"{path}?token=nope")[0] == 401


def test_with_a_token_the_websocket_is_refused_without_it(guarded):
    from websockets.exceptions import InvalidStatus

    with pytest.raises(InvalidStatus):
        with connect(f"ws://127.0.0.1:{guarded.api_port}/ws/browser?client=tab-x", open_timeout=10):
            pass
    with connect(f"ws://127.0.0.1:{guarded.api_port}/ws/browser?client=tab-x&token={TOKEN}", open_timeout=10) as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "controls"
    with pytest.raises(InvalidStatus):
        with connect(f"ws://127.0.0.1:{guarded.api_port}/ws/frames", open_timeout=10):
            pass
    with connect(f"ws://127.0.0.1:{guarded.api_port}/ws/frames?token={TOKEN}", open_timeout=10) as ws:
        assert isinstance(ws.recv(timeout=10), bytes)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["serve", "--host", "0.0.0.0"], "needs --token"),
        (["serve", "--token", "short"], "--token must be"),
    ],
)
def test_serve_refuses_an_open_bind_without_a_token(argv, message, capsys, monkeypatch):
    from studio.cli import main

    monkeypatch.delenv("STUDIO_TOKEN", raising=False)
    assert main(argv) == 2
    assert message in capsys.readouterr().err


@pytest.mark.timeout(180)  # a frozen API hangs the requests below
def test_a_stderr_nobody_reads_does_not_freeze_the_api(tmp_path):
    """uvicorn logs each malformed request; with its log written from the event loop a full pipe
    stopped every request. Through the queue, the API keeps answering."""
    import socket
    import subprocess
    import sys
    from pathlib import Path

    port = free_port()
    studio = Path(sys.executable).with_name("studio")
    server = subprocess.Popen(
        [str(studio), "serve", "--no-browser-ui", "--api-port", str(port), "--sessions", str(tmp_path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )  # never read: it fills up
    try:
        status = f"http://127.0.0.1:{port}/api/status"
        deadline = time.monotonic() + 60
        while True:
            try:
                urllib.request.urlopen(status, timeout=2)
                break
            except OSError:
                assert time.monotonic() < deadline and server.poll() is None, "the server did not start"
                time.sleep(0.2)
        for _ in range(3000):  # each one a log line ("Invalid HTTP request received."): far more than a 64 KiB pipe
            with socket.create_connection(("127.0.0.1", port), timeout=5) as raw:
                raw.sendall(b"\x16\x03\x01 not http\r\n\r\n")
                try:
                    raw.recv(100)
                except OSError:
                    pass
        started = time.monotonic()
        reply = json.loads(urllib.request.urlopen(status, timeout=10).read())
        assert reply["env"] == "pendulum" and time.monotonic() - started < 5
    finally:
        import threading

        threading.Thread(target=server.stderr.read, daemon=True).start()  # let it write its way out
        server.terminate()
        server.wait(timeout=30)
