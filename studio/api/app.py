"""FastAPI app: ``GET /api/status``, the recorded sessions (``GET /api/sessions``,
``/api/sessions/{id}``, ``/api/sessions/{id}/files/{name}``; read-only, names validated) and
``WS /ws/browser`` (the page script's keys and buttons).

Browser messages (JSON): ``{"type": "press"|"release", "control": "ArrowRight", "source":
"keyboard"|"button", "t": <event time, ms since the epoch>}``. The server answers a connection
with ``{"type": "controls", "keys": {...}, "buttons": {...}, "method": ...}`` (again whenever a new
session changes them) and a bad message with ``{"type": "error", "message": ...}``; a bad message
changes nothing. A closed connection releases everything that client held.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import math
import re
import threading
import time
from pathlib import Path

import uvicorn
from fastapi import FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, JSONResponse

from studio.errors import StudioError
from studio.sessions.catalog import SessionNotFound, list_files, list_sessions, read_metadata, session_file, session_folder

CLIENT_ID = re.compile(r"^[A-Za-z0-9_.:-]{1,64}$")
MAX_MESSAGE = 4096


def token_matches(token: str | None, headers, query) -> bool:
    """No token configured: everything is allowed. Else ``Authorization: Bearer <token>`` or
    ``?token=<token>`` must match (compared in constant time)."""
    if token is None:
        return True
    offered = query.get("token")
    authorization = headers.get("authorization", "")
    if authorization.lower().startswith("bearer "):
        offered = authorization[7:].strip()
    return offered is not None and hmac.compare_digest(offered.encode(), token.encode())


def create_app(studio, token: str | None = None) -> FastAPI:
    """``studio``: the running StudioApp (its ``session`` and ``controls_for_page()``). With a
    ``token``, every HTTP request and websocket must present it (401 / close code 1008)."""
    app = FastAPI(title="studio API", description="Status of the teaching studio, its recorded sessions (read-only) and the browser's key channel.")
    app.state.browsers = set()

    @app.middleware("http")
    async def require_token(request: Request, call_next):
        if not token_matches(token, request.headers, request.query_params):
            return JSONResponse({"detail": "missing or wrong token: send 'Authorization: Bearer <token>' or ?token=<token>"},
                                status_code=401, headers={"WWW-Authenticate": "Bearer"})
        return await call_next(request)

    @app.get("/api/status")
    def status() -> dict:
        """Env, method, step, episode and connected browser tabs of the current session."""
        session = studio.session
        view = session.view
        return {"session": session.id, "env": session.config.env, "method": session.config.method,
                "step": view.step, "episode": view.episode, "running": session.running,
                "evaluating": view.evaluating, "error": session.error,
                "browsers": sorted(app.state.browsers), "wm_iterations": session.learner.wm_iterations}

    def sessions_root() -> Path:
        return Path(studio.session.config.sessions_dir)

    @app.get("/api/sessions")
    def sessions() -> list[dict]:
        """Every recorded session (id, participant, env, method, steps, status, times), oldest first."""
        return list_sessions(sessions_root())

    @app.get("/api/sessions/{session_id}")
    def session_detail(session_id: str) -> dict:
        """One session's session.json and the names of its files."""
        folder = _or_http_error(lambda: session_folder(sessions_root(), session_id))
        metadata = _or_http_error(lambda: read_metadata(folder))
        return {"id": session_id, "metadata": metadata, "files": list_files(folder)}

    @app.get("/api/sessions/{session_id}/files/{name:path}")
    def session_download(session_id: str, name: str) -> FileResponse:
        """Download one file of a session, e.g. episodes.csv or steps/000000.npz (read-only)."""
        path = _or_http_error(lambda: session_file(sessions_root(), session_id, name))
        return FileResponse(path, filename=path.name)

    @app.websocket("/ws/browser")
    async def browser(websocket: WebSocket, client: str = "") -> None:
        if not token_matches(token, websocket.headers, websocket.query_params):
            await websocket.close(code=1008)  # before accept: the handshake is refused (403)
            return
        await websocket.accept()
        if not CLIENT_ID.match(client):
            await websocket.send_json({"type": "error", "message": "the client query parameter must be 1-64 of A-Z a-z 0-9 _ . : -"})
            await websocket.close(code=1008)
            return
        client_id = f"browser:{client}"
        app.state.browsers.add(client_id)
        studio.session.recorder.event({"type": "connect", "client": client_id, "wall": time.time()})
        sent_controls = None
        try:
            while True:
                controls = studio.controls_for_page()
                if controls != sent_controls:
                    await websocket.send_json({"type": "controls", **controls})
                    sent_controls = controls
                try:
                    text = await asyncio.wait_for(websocket.receive_text(), timeout=0.5)
                except asyncio.TimeoutError:
                    continue
                error = _handle_browser(studio, client_id, text)
                if error is not None:
                    await websocket.send_json({"type": "error", "message": error})
        except WebSocketDisconnect:
            pass
        finally:
            app.state.browsers.discard(client_id)
            studio.session.channel.release_client(client_id)
            studio.session.recorder.event({"type": "disconnect", "client": client_id, "wall": time.time()})

    return app


def _or_http_error(read):
    """Run a catalog read; a missing session or file is 404, a bad name 400, with the message."""
    try:
        return read()
    except SessionNotFound as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None
    except StudioError as exc:
        raise HTTPException(status_code=400, detail=str(exc)) from None


def _handle_browser(studio, client_id: str, text: str) -> str | None:
    """Apply one browser message; returns an error message for a bad one (which changes nothing)."""
    if len(text) > MAX_MESSAGE:
        return f"message too long ({len(text)} > {MAX_MESSAGE} characters)"
    try:
        message = json.loads(text)
    except json.JSONDecodeError as exc:
        return f"not JSON: {exc.msg}"
    if not isinstance(message, dict):
        return "a message must be a JSON object"
    kind, control, t_client = message.get("type"), message.get("control"), message.get("t")
    if kind not in ("press", "release"):
        return "type must be 'press' or 'release'"
    session = studio.session
    by_key = studio.control_map()
    if control not in by_key:
        return f"unknown control {control!r}: this session has {', '.join(by_key)}"
    if t_client is not None and (not isinstance(t_client, (int, float)) or isinstance(t_client, bool) or not math.isfinite(t_client)):
        return "t must be a finite number (ms since the epoch) or absent"
    source = message.get("source", "keyboard")
    if source not in ("keyboard", "button"):
        return "source must be 'keyboard' or 'button'"
    if kind == "press":
        session.channel.press(client=client_id, control=control, source=source, t_client=t_client,
                              **by_key[control].feedback(session.config.method))
    else:
        session.channel.release(client=client_id, control=control)
    session.recorder.event({"type": kind, "client": client_id, "control": control, "source": source,
                            "t_client": t_client, "t_server": time.time(), "step": session.view.step})
    return None


class ApiServer:
    """uvicorn serving the app from a background thread."""

    def __init__(self, app: FastAPI, *, host: str, port: int) -> None:
        self.server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning", ws_max_size=1 << 20))
        self._thread = threading.Thread(target=self.server.run, name="api", daemon=True)

    def start(self, timeout: float = 10.0) -> None:
        self._thread.start()
        deadline = time.monotonic() + timeout
        while not self.server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the API server did not start (is the port in use?)")
            time.sleep(0.02)

    def stop(self) -> None:
        self.server.should_exit = True
        self._thread.join(timeout=10)
