"""`studio serve`: the teaching studio (viser UI on --port, API on --api-port) until Ctrl-C."""

from __future__ import annotations

import contextlib
import io
import signal
import socket
import sys
import threading

import torch

from studio.config import ServeConfig
from studio.errors import StudioError


class StudioServer:
    """The UI, the API and the current session, started and stopped together.

    ``ui.session`` is the current TeachingSession (tests and the API read it). ``host`` is where the
    API listens; the browser UI always listens on loopback (it holds the token in its page script).
    With a ``token`` every API request and websocket must present it.
    """

    def __init__(self, config: ServeConfig, *, host: str = "127.0.0.1", port: int = 8080, api_port: int = 8081,
                 token: str | None = None) -> None:
        self.config, self.host, self.port, self.api_port, self.token = config, host, port, api_port, token
        self.ui_host = host if is_loopback(host) else "127.0.0.1"
        self.ui = None
        self.api = None

    def start(self) -> "StudioServer":
        from studio.api import ApiServer, create_app
        from studio.runtime.session import TeachingSession
        from studio.ui.app import StudioApp

        torch.set_num_threads(1)
        sys.setswitchinterval(0.001)  # measured: keeps the 20 Hz loop's p99 period near 51 ms beside the learner
        _check_port_free(self.ui_host, self.port, "--port")
        _check_port_free(self.host, self.api_port, "--api-port")
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints its own banner; we print one line
            self.ui = StudioApp(session_factory=TeachingSession, config=self.config, host=self.ui_host, port=self.port,
                                api_port=self.api_port, api_token=self.token)
        try:
            self.api = ApiServer(create_app(self.ui, token=self.token), host=self.host, port=self.api_port)
            self.api.start()
        except BaseException:
            self.ui.close()
            raise
        return self

    @property
    def session(self):
        return self.ui.session

    @property
    def url(self) -> str:
        return f"http://{self.ui_host}:{self.port}"

    def stop(self) -> None:
        if self.api is not None:
            self.api.stop()
        if self.ui is not None:
            self.ui.close()

    def __enter__(self) -> "StudioServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def is_loopback(host: str) -> bool:
    return host in ("127.0.0.1", "localhost", "::1")


def serve(config: ServeConfig, *, host: str = "127.0.0.1", port: int = 8080, api_port: int = 8081,
          token: str | None = None) -> None:
    """Run until SIGINT/SIGTERM; the session is closed (and its folder completed) on the way out."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with StudioServer(config, host=host, port=port, api_port=api_port, token=token) as server:
        print(f"studio: serving {server.url}  ({config.env}, {config.method}; API on :{api_port}; "
              f"recording to {server.session.folder}; Ctrl-C stops)", flush=True)
        stop.wait()


def _check_port_free(host: str, port: int, flag: str) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as exc:
            raise StudioError(f"{flag} {port}: cannot listen on {host}:{port} ({exc.strerror}); is another studio running?") from None
