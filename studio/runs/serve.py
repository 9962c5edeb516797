"""`studio serve`: the teaching studio (viser UI on --port, API on --api-port) until Ctrl-C.

With ``browser_ui=False`` (``--no-browser-ui``, implied by ``--clock lockstep``) only the API
runs: a ``HeadlessStudio`` holds the session instead of the viser app.

It starts both data flows and stands on neither: the key press -> learner update flow runs from
the API through the session (``studio.runtime.protocol.Session``: its ``controls`` and
``channel``) to its learner, and the env step -> browser frame flow from the session's loop
through the UI publisher to viser. Both sessions, real time and lockstep, are made here
(``make_session``).
"""

from __future__ import annotations

import contextlib
import gc
import io
import signal
import socket
import sys
import threading
import time

import torch

from studio.core.config import ServeConfig
from studio.core.errors import StudioError


def make_session(config: ServeConfig, resume=None, metadata: dict | None = None, world_model_init=None):
    """A real-time TeachingSession (continuing the folder ``resume``, if given) or, with clock
    "lockstep", a LockstepSession; ``metadata`` goes into session.json; ``world_model_init``
    (``studio.runtime.world_model_io.WorldModelInit``) is the world model a new session starts from."""
    if config.clock == "lockstep":
        if resume is not None:
            raise StudioError("a lockstep session reproduces a simulate run from its start: it cannot be resumed")
        from studio.runtime.lockstep import LockstepSession

        return LockstepSession(config, metadata=metadata, world_model_init=world_model_init)
    from studio.runtime.session import TeachingSession

    return TeachingSession(config, resume=resume, metadata=metadata, world_model_init=world_model_init)


def _factory(resume, world_model_init=None):
    """The UI's session factory: the first session resumes ``resume``; later ones are new. New
    sessions start from ``world_model_init`` while they fit it (a session the page starts for
    another env starts cold, and its session.json says so)."""
    pending = [resume]

    def make(config: ServeConfig):
        folder, pending[0] = pending[0], None
        init = world_model_init if world_model_init is not None and world_model_init.fits(env=config.env, model=config.model) else None
        return make_session(config, resume=folder, world_model_init=init)

    return make


class HeadlessStudio:
    """What the API needs of the studio when no browser UI runs: the current session.

    With a ``study`` (a StudyRunner's arguments: the Study, the participant, the studies folder
    and, for a dry run, ``"pilot": True``)
    the runner makes the sessions, one per teaching phase; between them ``session`` may be None.
    """

    def __init__(self, config: ServeConfig, resume=None, study: dict | None = None, world_model_init=None) -> None:
        self.sessions_dir = config.sessions_dir
        self.study_runner = None
        self.session = None
        if study is None:
            self._use(make_session(config, resume=resume, world_model_init=world_model_init))
            return
        from studio.study.runner import StudyRunner

        self.study_runner = StudyRunner(
            study["study"],
            study["participant"],
            studies=study["studies"],
            base=config,
            make_session=make_session,
            on_session=self._use,
            pilot=bool(study.get("pilot")),
        )

    def _use(self, session) -> None:
        self.session = session

    def close(self) -> None:
        if self.study_runner is not None:
            self.study_runner.close()
        elif self.session is not None:
            self.session.close()


class StudioServer:
    """The UI, the API and the current session, started and stopped together.

    ``ui.session`` is the current session (tests and the API read it). ``host`` is where the
    API listens; the browser UI always listens on loopback. Both ports answer only to their own
    names (loopback, ``host``, ``allow_hosts``) and only the studio's page (or ``allow_origins``)
    may open their websockets; the page's address carries the page secret (``page_token``), which
    the page's doors need. With a ``token`` every API request and websocket must present it (and
    it is the page secret). ``world_model_init``: the world model new sessions start from
    (``studio serve --world-model``).
    """

    def __init__(
        self,
        config: ServeConfig,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        api_port: int = 8081,
        token: str | None = None,
        browser_ui: bool = True,
        resume=None,
        study: dict | None = None,
        world_model_init=None,
        allow_hosts=(),
        allow_origins=(),
    ) -> None:
        if world_model_init is not None and (resume is not None or study is not None):
            raise StudioError(
                "--world-model starts new sessions: a resumed session keeps its checkpoint's world model, "
                "and a study pins its sessions' settings in the study file"
            )
        self.config, self.host, self.port, self.api_port, self.token = config, host, port, api_port, token
        self.resume, self.study, self.world_model_init = resume, study, world_model_init
        self.browser_ui = browser_ui and config.clock == "realtime"
        self.ui_host = host if is_loopback(host) else "127.0.0.1"
        from studio.api.access import Doors

        self.doors = Doors.for_server(
            host=host,
            page_port=self.port if self.browser_ui else None,
            allow_hosts=allow_hosts,
            allow_origins=allow_origins,
            token=token,
            page_secret=self.browser_ui,
        )  # no page, no page secret: its doors are a script's
        self.ui = None
        self.api = None

    def start(self) -> StudioServer:
        from studio.api import ApiServer, create_app
        from studio.core.threads import keep_freed_memory, learner_torch_threads

        torch.set_num_threads(learner_torch_threads())  # process-wide: 1 on 2 cores
        keep_freed_memory()
        sys.setswitchinterval(0.001)  # measured: keeps the 20 Hz loop's p99 period near 51 ms beside the learner
        if self.browser_ui:
            check_port_free(self.ui_host, self.port, "--port")
        check_port_free(self.host, self.api_port, "--api-port")
        if self.browser_ui:
            from studio.ui.app import StudioApp

            with contextlib.redirect_stdout(io.StringIO()):  # viser prints its own banner; we print one line
                self.ui = StudioApp(
                    session_factory=make_session if self.study else _factory(self.resume, self.world_model_init),
                    config=self.config,
                    host=self.ui_host,
                    port=self.port,
                    api_port=self.api_port,
                    doors=self.doors,
                    study=self.study,
                )
        else:
            self.ui = HeadlessStudio(self.config, resume=self.resume, study=self.study, world_model_init=self.world_model_init)
        try:
            self.api = ApiServer(
                create_app(self.ui, doors=self.doors), host=self.host, port=self.api_port, realtime=self.config.loop_priority == "realtime"
            )
            self.api.start()
        except BaseException:
            self.ui.close()
            raise
        # The ~345,000 objects that torch, viser and the rest create on import made every full
        # garbage collection a 115 ms pause of the whole process, the control loop included (six of
        # them in a session's first seconds, measured with gc.callbacks). Frozen, a full collection
        # looks only at what the session makes: under 1 ms.
        gc.collect()
        gc.freeze()
        return self

    @property
    def session(self):
        return self.ui.session

    @property
    def page_token(self) -> str | None:
        """The page secret: what the page's doors (``/ws/browser``, ``/ws/frames``) take as ``?token=``."""
        return self.doors.page_token

    @property
    def url(self) -> str:
        """The browser UI's address, with its page secret (headless: the API's)."""
        if not self.browser_ui:
            return self.api_url
        host = f"[{self.ui_host}]" if ":" in self.ui_host else self.ui_host
        return f"http://{host}:{self.port}/?token={self.page_token}"

    @property
    def api_url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.api_port}"

    def stop(self) -> None:
        if self.api is not None:
            self.api.stop()
        if self.ui is not None:
            self.ui.close()
        gc.unfreeze()  # a process that serves again (the tests) collects this server's cycles

    def __enter__(self) -> StudioServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def is_loopback(host: str) -> bool:
    return host in ("127.0.0.1", "localhost", "::1")


def serve(
    config: ServeConfig,
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    api_port: int = 8081,
    token: str | None = None,
    browser_ui: bool = True,
    resume=None,
    study: dict | None = None,
    world_model_init=None,
    allow_hosts=(),
    allow_origins=(),
    open_page: bool = False,
) -> None:
    """Run until SIGINT/SIGTERM (or, lockstep with ``steps``, until they are done); the session is
    closed (and its folder completed) on the way out. New sessions start from ``world_model_init``."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with StudioServer(
        config,
        host=host,
        port=port,
        api_port=api_port,
        token=token,
        browser_ui=browser_ui,
        resume=resume,
        study=study,
        world_model_init=world_model_init,
        allow_hosts=allow_hosts,
        allow_origins=allow_origins,
    ) as server:
        opens = open_page and server.browser_ui
        if study is not None:
            runner = server.ui.study_runner
            where = f"open {server.url}" if server.browser_ui else f"the API on {server.api_url} (GET /api/study, POST /api/study/answer)"
            pilot = (
                (f" (PILOT: progress in {runner.protocol.path.parent}, sessions in {config.sessions_dir}; not among the participants)")
                if study.get("pilot")
                else ""
            )
            print(
                f"studio: study {study['study'].name}{pilot}, participant {study['participant']} at {runner.protocol.phase}: "
                f"{where}; Ctrl-C stops",
                flush=True,
            )
            if opens:
                _open_in_browser(server.url)
            while not stop.wait(0.2) and not runner.protocol.done:
                pass
            if runner.protocol.done:
                time.sleep(1.0)  # the last answer's reply reaches the page before the server goes
                print(f"studio: {study['participant']} has finished study {study['study'].name}", flush=True)
            return
        what = f"{config.env}, {config.method}"
        if config.clock == "lockstep":
            what += f", lockstep{f' for {config.steps} steps' if config.steps else ''}: waiting for `studio teach --url {server.api_url}`"
        if server.browser_ui:
            where = f"{server.url}  ({what}; API on :{api_port}"
        else:
            where = f"the API on {server.api_url}  ({what}; no browser UI"
        verb = (
            f"continuing {server.session.folder} after step {server.session.resumed_from}"
            if resume
            else f"recording to {server.session.folder}"
        )
        print(f"studio: serving {where}; {verb}; Ctrl-C stops)", flush=True)
        if opens:
            _open_in_browser(server.url)
        finished = server.session.finished  # a real-time session never finishes by itself
        while not stop.wait(0.2):
            if finished.is_set():
                time.sleep(1.0)  # the teachers read the end message before the server goes
                print(f"studio: the session ran its {config.steps} steps; recorded in {server.session.folder}", flush=True)
                break


def check_port_free(host: str, port: int, flag: str) -> None:
    """StudioError, naming ``flag``, where nothing can listen on ``host:port`` (another studio, say)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as exc:
            raise StudioError(f"{flag} {port}: cannot listen on {host}:{port} ({exc.strerror}); is another studio running?") from None


def _open_in_browser(url: str) -> None:
    """Open the page in the user's browser, after its address is printed and without waiting: on a
    machine with only a console browser (w3m, lynx) Python's webbrowser runs it in the terminal and
    waits for it to exit; with no browser at all nothing happens."""
    import webbrowser

    threading.Thread(target=webbrowser.open, args=(url,), name="open-page", daemon=True).start()
