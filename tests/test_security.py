"""Who may use `studio serve`: foreign Host names and web origins are refused on both ports, the page
and its doors need the page's key, and scripts on this machine (studio teach, curl) keep working."""

import http.client
import json
import logging

import pytest
from helpers import free_port
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from studio.api.access import Doors, host_name
from studio.core.config import serve_config
from studio.runs.serve import StudioServer

EVIL = "http://evil.example"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    config = serve_config(sessions_dir=str(tmp_path_factory.mktemp("sessions")), episode_steps=50)
    with StudioServer(config, port=free_port(), api_port=free_port(), allow_hosts=("lab-pc.local",)) as running:
        yield running


def _get(port: int, path: str, headers: dict | None = None) -> tuple[int, bytes]:
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        connection.request("GET", path, headers=headers or {})
        response = connection.getresponse()
        return response.status, response.read()
    finally:
        connection.close()


def _steps_with_h(session) -> int:
    return sum(1 for _, h, _ in list(session.learner.received) if any(h))


@pytest.mark.parametrize(
    "header, name",
    [
        ("127.0.0.1:8081", "127.0.0.1"),
        ("[::1]:8080", "::1"),
        ("LocalHost", "localhost"),
        ("localhost.", "localhost"),
        ("evil.example:8081", "evil.example"),
        ("", None),
        ("[::1", None),
    ],
)
def test_host_names_are_read_without_their_port(header, name):
    assert host_name(header) == name


def test_a_foreign_host_gets_400_and_no_content_on_both_ports(server):
    folder = server.session.folder
    api_paths = ["/api/status", "/api/sessions", f"/api/sessions/{folder.name}", f"/api/sessions/{folder.name}/files/session.json"]
    for port, paths in ((server.api_port, api_paths), (server.port, [f"/?token={server.page_token}", "/index.html"])):
        for path in paths:
            status, body = _get(port, path, {"Host": f"evil.example:{port}"})
            assert status == 400, (port, path, status)
            assert b"Host" in body and folder.name.encode() not in body and b"<html" not in body.lower()
    # the server's own names, and --allow-host, pass
    for host in ("127.0.0.1", "localhost", "[::1]", "lab-pc.local"):
        status, body = _get(server.api_port, "/api/sessions", {"Host": f"{host}:{server.api_port}"})
        assert status == 200 and folder.name.encode() in body, host
        assert _get(server.port, f"/?token={server.page_token}", {"Host": f"{host}:{server.port}"})[0] == 200, host


def test_the_page_needs_its_key(server):
    assert server.url.endswith(f"?token={server.page_token}") and len(server.page_token) >= 20
    assert _get(server.port, f"/?token={server.page_token}")[0] == 200
    for path in ("/", "/index.html", "/?token=wrong"):
        status, body = _get(server.port, path)
        assert status == 401 and b"address `studio serve` printed" in body and b"<html" not in body.lower(), path


def test_a_foreign_origin_is_refused_at_every_websocket_even_with_the_key(server):
    key = server.page_token
    doors = [
        f"ws://127.0.0.1:{server.api_port}/ws/browser?client=tab-evil&token={key}",
        f"ws://127.0.0.1:{server.api_port}/ws/frames?token={key}",
        f"ws://127.0.0.1:{server.api_port}/ws/teacher?client=evil",
        f"ws://127.0.0.1:{server.port}/",
    ]
    before = _steps_with_h(server.session)
    for url in doors:
        with pytest.raises(InvalidStatus) as refused:
            with connect(url, origin=EVIL, open_timeout=10, subprotocols=["viser-v1.1.1"] if url.endswith("/") else None) as ws:
                ws.send(json.dumps({"type": "press", "control": "ArrowRight"}))
        assert refused.value.response.status_code == 403, url
        assert b"evil.example may not use this studio" in refused.value.response.body, url
    assert server.session.channel.held() == [] and _steps_with_h(server.session) == before
    # the studio's own page origin gets in
    with connect(doors[0].replace("tab-evil", "tab-own"), origin=f"http://127.0.0.1:{server.port}", open_timeout=10) as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "controls"


def test_a_foreign_origin_cannot_call_the_api(server):
    for path in ("/api/status", "/api/sessions"):
        status, body = _get(server.api_port, f"{path}?token={server.page_token}", {"Origin": EVIL})
        assert status == 403 and b"evil.example" in body
    # the page's own origin may, with its key; without the key it is refused
    own = {"Origin": f"http://localhost:{server.port}"}
    status, _ = _get(server.api_port, f"/api/status?token={server.page_token}", own)
    assert status == 200
    assert _get(server.api_port, "/api/status", own)[0] == 401


def test_the_page_doors_need_the_key_and_a_script_door_does_not(server, caplog):
    with caplog.at_level(logging.WARNING, logger="studio.api.access"):
        for url in (
            f"ws://127.0.0.1:{server.api_port}/ws/browser?client=tab-x",
            f"ws://127.0.0.1:{server.api_port}/ws/browser?client=tab-x&token=wrong-key",
            f"ws://127.0.0.1:{server.api_port}/ws/frames",
        ):
            for _ in range(3):
                with pytest.raises(InvalidStatus) as refused:
                    with connect(url, open_timeout=10):
                        pass
                assert refused.value.response.status_code == 401
                assert b"page key" in refused.value.response.body
    # logged once per door however often it knocks, and never a traceback
    records = [r for r in caplog.records if "page key" in r.getMessage()]
    assert 1 <= len(records) <= 2 and not any(r.exc_info for r in records)
    # no Origin, no key: a script on this machine (studio teach's socket, curl's status)
    with connect(f"ws://127.0.0.1:{server.api_port}/ws/teacher?client=script", open_timeout=10) as ws:
        assert json.loads(ws.recv(timeout=10))["type"] in ("hello", "step")
    assert _get(server.api_port, "/api/status")[0] == 200


def test_doors_of_a_wildcard_server_include_this_machine_and_allowed_origins():
    import socket

    doors = Doors.for_server(host="0.0.0.0", page_port=8080, allow_origins=("http://Kiosk:9000/",), token="t" * 20)
    assert socket.gethostname().lower() in doors.hosts and "127.0.0.1" in doors.hosts
    assert doors.origin_refusal("http://kiosk:9000") is None and doors.origin_refusal("http://127.0.0.1:8080") is None
    assert doors.origin_refusal("http://127.0.0.1:9999") is not None and doors.page_token == "t" * 20


@pytest.mark.parametrize(
    "argv, message",
    [
        (["serve", "--allow-host", "http://x"], "--allow-host"),
        (["serve", "--allow-origin", "evil.example"], "--allow-origin"),
        (["serve", "--allow-origin", "http://a/path"], "--allow-origin"),
    ],
)
def test_bad_door_flags_get_a_clear_message(argv, message, capsys):
    from studio.cli import main

    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_serve_takes_the_learning_rules_settings_as_simulate_does(monkeypatch, tmp_path):
    """--credit-steps and the other D-COACH / imitation flags reach a served session's config."""
    import studio.runs.serve as serve_module
    from studio.cli import main

    captured = {}
    monkeypatch.setattr(serve_module, "serve", lambda config, **kwargs: captured.update(config=config, **kwargs))
    assert (
        main(
            [
                "serve",
                "--sessions",
                str(tmp_path / "s"),
                "--credit-steps",
                "7",
                "--error-magnitude",
                "0.5",
                "--imitation-lr",
                "0.01",
                "--allow-host",
                "lab-pc.local",
            ]
        )
        == 0
    )
    config = captured["config"]
    assert config.dcoach.credit_steps == 7 and config.dcoach.error_magnitude == 0.5 and config.imitation.learning_rate == 0.01
    assert captured["allow_hosts"] == ("lab-pc.local",)
    assert main(["serve", "--resume", "nosuch", "--credit-steps", "3"]) == 2
