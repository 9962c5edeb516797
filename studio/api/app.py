"""FastAPI app: ``GET /api/status``, the recorded sessions (``GET /api/sessions``,
``/api/sessions/{id}``, ``/api/sessions/{id}/files/{name}``; read-only, names validated),
``WS /ws/teacher`` (scripted teachers) and ``WS /ws/browser`` (the page script's keys and buttons).

Teacher messages (JSON), server -> client: ``hello`` once (session, env, method, action_dim,
clock, whether the state is sent), ``episode`` at each episode start (``context``: what a remote
oracle needs once per episode, with --allow-scripted-teacher), ``step`` every step (step,
episode, t, agent_action, evaluating; ``state`` with --allow-scripted-teacher; ``obs_png``, a
base64 PNG of the 64x64 input, for ``?obs=png``), ``evaluation`` (lockstep), ``end``, and
``error`` for a bad message. Client -> server, answering a step: ``{"type": "feedback", "step":
N, "h": [-1|0|1, ...]}`` (D-COACH), ``{"type": "action", "step": N, "action": [a in [-1, 1],
...]}`` (HG-DAgger, DAgger) or ``{"type": "none", "step": N}``; a simulated teacher may add
``"erred": true`` to an answer that is one of its deliberate mistakes (recorded as the step's
``teacher_erred``). In lockstep the answer must be
for the step the session waits on, once; in real time for one of the last REALTIME_WINDOW steps
announced, and it applies to the next step taken.

Browser messages (JSON): ``{"type": "press"|"release", "control": "ArrowRight", "source":
"keyboard"|"button", "t": <event time, ms since the epoch>}``. The server answers a connection
with ``{"type": "controls", "keys": {...}, "buttons": {...}, "method": ...}`` (again whenever a new
session changes them) and a bad message with ``{"type": "error", "message": ...}``; a bad message
changes nothing. A closed connection releases everything that client held.
"""

from __future__ import annotations

import asyncio
import base64
import hmac
import itertools
import json
import logging
import logging.handlers
import math
import queue
import re
import sys
import threading
import time
from pathlib import Path

import uvicorn
from fastapi import FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, JSONResponse

import cv2
import numpy as np

from studio.errors import StudioError
from studio.sessions.catalog import SessionNotFound, effective_status, list_files, list_sessions, read_metadata, session_file, session_folder

CLIENT_ID = re.compile(r"^[A-Za-z0-9_.:-]{1,64}$")
MAX_MESSAGE = 4096
MAX_TEACHER_MESSAGE = 65_536  # characters; the websocket itself takes up to WS_MAX_BYTES, so larger ones get an error reply
WS_MAX_BYTES = 4 << 20
OUTBOX = 256  # messages queued for a teacher that reads slowly; beyond that its oldest are dropped
REALTIME_WINDOW = 3  # real time: an answer may be for any of the last 3 steps announced
TEACHER_KINDS = {"feedback": "h", "action": "action", "none": None}


API_DESCRIPTION = """Status of the teaching studio, its recorded sessions (read-only), and two websockets
(which OpenAPI cannot list, so they are described here).

**`WS /ws/teacher?client=NAME[&obs=png][&token=TOKEN]`**: a scripted teacher (`studio teach` is one).
The server sends `hello` (session, env, method, action_dim, clock, seed, steps, and `state`: whether the
true state is sent, only with `studio serve --allow-scripted-teacher`), then `episode` at each episode
start (`context`: e.g. CarRacing's track, for scripted sessions), `step` every step (`step`, `episode`, `t`,
`agent_action` in [-1, 1], `evaluating`, `state` for scripted sessions, `obs_png` with `obs=png`),
`evaluation` (lockstep: returns on the fixed evaluation seeds), `end`, and `error` for a bad message.

Answer a step with `{"type": "feedback", "step": N, "h": [-1|0|1, ...]}` (D-COACH),
`{"type": "action", "step": N, "action": [...]}` (HG-DAgger, DAgger; values in [-1, 1]) or
`{"type": "none", "step": N}`. A simulated teacher may add `"erred": true` to an answer that is one of its
deliberate mistakes (`studio teach --error-prob`); the session records it as the step's `teacher_erred`.
With `--clock lockstep` each step waits for one answer to it (up to
`--answer-timeout`); in real time an answer for one of the last 3 steps applies to the next step decided.
A malformed, out-of-range, past, future or duplicate answer gets an `error` and changes nothing.

**`WS /ws/browser?client=TAB`**: the page's keys and buttons, `{"type": "press"|"release", "control": KEY}`.

With `--token`, every request and websocket presents it (`Authorization: Bearer TOKEN` or `?token=TOKEN`).
"""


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


def create_app(studio, token: str | None = None, page_origins: list[str] | None = None) -> FastAPI:
    """``studio``: the running StudioApp (its ``session`` and ``controls_for_page()``). With a
    ``token``, every HTTP request and websocket must present it (401 / close code 1008).
    ``page_origins``: the browser UI's addresses, whose page script may call the API (CORS)."""
    app = FastAPI(title="studio API", description=API_DESCRIPTION)
    app.state.browsers = set()
    app.state.teacher_numbers = itertools.count(1)

    @app.middleware("http")
    async def require_token(request: Request, call_next):
        if not token_matches(token, request.headers, request.query_params):
            return JSONResponse({"detail": "missing or wrong token: send 'Authorization: Bearer <token>' or ?token=<token>"},
                                status_code=401, headers={"WWW-Authenticate": "Bearer"})
        return await call_next(request)

    if page_origins:  # added last, so it runs first: a preflight needs no token
        app.add_middleware(CORSMiddleware, allow_origins=page_origins, allow_methods=["GET", "POST"],
                           allow_headers=["Authorization", "Content-Type"])

    @app.get("/api/status")
    def status() -> dict:
        """Env, method, step, episode and connected browser tabs of the current session."""
        session = studio.session
        runner = getattr(studio, "study_runner", None)
        if session is None:  # a study between its teaching phases, before the first
            return {"session": None, "study": runner.state() if runner is not None else None}
        view = session.view
        status = {"session": session.id, "env": session.config.env, "method": session.config.method,
                  "clock": session.config.clock, "step": view.step, "episode": view.episode, "running": session.running,
                  "evaluating": view.evaluating, "error": session.error, "browsers": sorted(app.state.browsers),
                  "teachers": session.teachers.clients(), "scripted_teacher_state": session.config.allow_scripted_teacher,
                  "wm_iterations": session.learner.wm_iterations,
                  "learner": session.learner.stats() if hasattr(session.learner, "stats") else None,
                  "prediction_quality": session.prediction_quality,
                  "threads": {t.name: t.native_id for t in threading.enumerate()}}
        stage = getattr(session, "stage_info", None)
        if stage is not None:  # with stages: the current one (studio.envs.stages)
            status["stage"] = stage
        if session.config.clock == "lockstep":
            status.update(evaluations=session.evaluations, finished=session.finished.is_set(),
                          waiting_for_teacher=session.waiting_for_teacher, steps=session.config.steps)
        if runner is not None:
            status["study"] = runner.state()
        return status

    def study_runner():
        runner = getattr(studio, "study_runner", None)
        if runner is None:
            raise HTTPException(status_code=404, detail="this server runs no study (start it with --study NAME --participant ID)")
        return runner

    @app.get("/api/study")
    def study_state() -> dict:
        """The participant's current step of the study protocol, with what the page shows for it."""
        return study_runner().state()

    @app.post("/api/study/answer")
    async def study_answer(request: Request) -> dict:
        """Answer the current step: {"phase": "tlx:0", "answer": {...}} (consent {"agree": true}, form {field: value},
        instructions {}, tlx {scale: 0..100 in steps of 5}, preference {"choice": method, "reason": text})."""
        runner = study_runner()
        body = await _json_body(request)
        if not isinstance(body.get("phase"), str):
            raise HTTPException(status_code=400, detail='send {"phase": "<the current phase>", "answer": {...}}')
        try:
            return runner.answer(body["phase"], body.get("answer"))
        except StudioError as exc:
            raise HTTPException(status_code=400, detail=str(exc)) from None

    @app.post("/api/study/pause")
    async def study_pause(request: Request) -> dict:
        """The experimenter pauses or resumes the teaching phase: {"paused": true|false}."""
        runner = study_runner()
        body = await _json_body(request)
        if not isinstance(body.get("paused"), bool):
            raise HTTPException(status_code=400, detail='send {"paused": true} or {"paused": false}')
        try:
            runner.pause(body["paused"])
        except StudioError as exc:
            raise HTTPException(status_code=400, detail=str(exc)) from None
        return runner.state()

    def sessions_root() -> Path:
        return Path(getattr(studio, "sessions_dir", None) or studio.session.config.sessions_dir)

    @app.get("/api/sessions")
    def sessions() -> list[dict]:
        """Every recorded session (id, participant, env, method, steps, status, times), oldest first."""
        return list_sessions(sessions_root())

    @app.get("/api/sessions/{session_id}")
    def session_detail(session_id: str) -> dict:
        """One session's session.json and the names of its files."""
        folder = _or_http_error(lambda: session_folder(sessions_root(), session_id))
        metadata = _or_http_error(lambda: read_metadata(folder))
        return {"id": session_id, "status": effective_status(metadata), "metadata": metadata, "files": list_files(folder)}

    @app.get("/api/sessions/{session_id}/files/{name:path}")
    def session_download(session_id: str, name: str) -> FileResponse:
        """Download one file of a session, e.g. episodes.csv or steps/000000.npz (read-only)."""
        path = _or_http_error(lambda: session_file(sessions_root(), session_id, name))
        return FileResponse(path, filename=path.name)

    @app.websocket("/ws/teacher")
    async def teacher(websocket: WebSocket, client: str = "teacher", obs: str = "") -> None:
        """A scripted teacher: step announcements out, answers in (see the module docstring)."""
        if not token_matches(token, websocket.headers, websocket.query_params):
            await websocket.close(code=1008)
            return
        await websocket.accept()
        if not CLIENT_ID.match(client) or obs not in ("", "png"):
            await websocket.send_json({"type": "error", "message": "client must be 1-64 of A-Z a-z 0-9 _ . : - and obs empty or 'png'"})
            await websocket.close(code=1008)
            return
        session = studio.session
        if session is None:
            await websocket.send_json({"type": "error", "message": "no session is running now (a study between its "
                                       "teaching phases); try again shortly"})
            await websocket.close(code=1013)
            return
        client_id = f"teacher:{client}:{next(app.state.teacher_numbers)}"
        loop = asyncio.get_running_loop()
        outbox: asyncio.Queue = asyncio.Queue(maxsize=OUTBOX)

        def offer(message: dict) -> None:  # on the event loop
            if outbox.full():
                outbox.get_nowait()  # a slow reader loses its oldest messages, never the session its pace
            outbox.put_nowait(message)

        def deliver(message: dict) -> None:  # any thread; never blocks
            try:
                loop.call_soon_threadsafe(offer, message)
            except RuntimeError:  # the event loop is closing
                pass

        async def send_loop() -> None:
            while True:
                message = await outbox.get()
                await websocket.send_text(_encode(message, png=obs == "png"))

        await websocket.send_json({"type": "hello", "client": client_id, "session": session.id, "env": session.config.env,
                                   "method": session.config.method, "action_dim": session.action_dim,
                                   "clock": session.config.clock, "episode_steps": session.config.episode_steps,
                                   "state": session.config.allow_scripted_teacher, "step": session.step,
                                   "seed": session.config.seed, "steps": session.config.steps})
        session.teachers.join(client_id, deliver)
        session.recorder.event({"type": "connect", "client": client_id, "wall": time.time()})
        sender = asyncio.create_task(send_loop())
        received = None
        try:
            while True:
                if received is None:
                    received = asyncio.create_task(websocket.receive())
                done, _ = await asyncio.wait({received, sender}, timeout=1.0, return_when=asyncio.FIRST_COMPLETED)
                if sender in done:
                    break  # the client went away while we were sending
                if received not in done:
                    if studio.session is not session:  # a new session replaced this one: reconnect to it
                        await websocket.close(code=1012)
                        break
                    continue
                frame, received = received.result(), None
                if frame["type"] == "websocket.disconnect":
                    break
                text = frame.get("text")
                if text is None:
                    error = "send text frames of JSON, not binary"
                else:
                    error = _handle_teacher(session, client_id, text)
                if error is not None:
                    offer({"type": "error", "message": error, "step": session.step})
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            session.teachers.leave(client_id)
            for task in (sender, received):
                if task is not None:
                    task.cancel()
            await asyncio.gather(*(t for t in (sender, received) if t is not None), return_exceptions=True)
            session.recorder.event({"type": "disconnect", "client": client_id, "wall": time.time()})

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
        if studio.session is None:
            await websocket.send_json({"type": "error", "message": "no session is running now; try again shortly"})
            await websocket.close(code=1013)
            return
        client_id = f"browser:{client}"
        app.state.browsers.add(client_id)
        studio.session.recorder.event({"type": "connect", "client": client_id, "wall": time.time()})
        sent_controls = None
        received = None  # one receive at a time, never cancelled: a frame that arrives is always read
        try:
            while True:
                controls = studio.controls_for_page()
                if controls != sent_controls:
                    await websocket.send_json({"type": "controls", **controls})
                    sent_controls = controls
                if received is None:
                    received = asyncio.create_task(websocket.receive())
                done, _ = await asyncio.wait({received}, timeout=0.5)
                if not done:
                    continue
                frame, received = received.result(), None
                if frame["type"] == "websocket.disconnect":
                    break
                text = frame.get("text")
                # a binary frame is bad input like any other: an error reply, never a traceback
                error = "send text frames of JSON, not binary" if text is None else _handle_browser(studio, client_id, text)
                if error is not None:
                    await websocket.send_json({"type": "error", "message": error})
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            if received is not None:
                received.cancel()
                await asyncio.gather(received, return_exceptions=True)
            app.state.browsers.discard(client_id)
            studio.session.channel.release_client(client_id)
            studio.session.recorder.event({"type": "disconnect", "client": client_id, "wall": time.time()})

    return app


async def _json_body(request: Request) -> dict:
    raw = await request.body()
    if len(raw) > MAX_TEACHER_MESSAGE:
        raise HTTPException(status_code=413, detail=f"body too long ({len(raw)} > {MAX_TEACHER_MESSAGE} bytes)")
    try:
        body = json.loads(raw, parse_constant=_reject_constant)
    except (json.JSONDecodeError, ValueError, UnicodeDecodeError) as exc:
        raise HTTPException(status_code=400, detail=f"not JSON: {exc}") from None
    if not isinstance(body, dict):
        raise HTTPException(status_code=400, detail="the body must be a JSON object")
    return body


def _or_http_error(read):
    """Run a catalog read; a missing session or file is 404, a bad name 400, with the message."""
    try:
        return read()
    except SessionNotFound as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None
    except StudioError as exc:
        raise HTTPException(status_code=400, detail=str(exc)) from None


def _encode(message: dict, *, png: bool) -> str:
    """A hub message as JSON text; the observation (private ``_obs``) as a PNG only if asked for."""
    out = {k: v for k, v in message.items() if k != "_obs"}
    if png and message.get("_obs") is not None:
        ok, data = cv2.imencode(".png", (np.clip(message["_obs"], 0, 1) * 255).astype(np.uint8))
        if ok:
            out["obs_png"] = base64.b64encode(data.tobytes()).decode()
    return json.dumps(out)


def _reject_constant(name: str):
    raise ValueError(f"{name} is not allowed (numbers must be finite)")


def _vector(message: dict, field: str, size: int, allowed: str):
    """``message[field]`` as a float32 vector of ``size`` finite numbers, or an error message."""
    value = message.get(field)
    if not isinstance(value, list) or len(value) != size:
        return None, f"{field} must be a list of {size} number(s) (one per action dimension)"
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
        return None, f"{field} must hold finite numbers only"
    vector = np.asarray(value, dtype=np.float64)
    if allowed == "sign" and not np.all(np.isin(vector, (-1.0, 0.0, 1.0))):
        return None, f"{field} values must be -1, 0 or 1"
    if allowed == "unit" and not np.all(np.abs(vector) <= 1.0):
        return None, f"{field} values must lie in [-1, 1] (the normalised action space)"
    return vector.astype(np.float32), None


def _handle_teacher(session, client_id: str, text: str) -> str | None:
    """Check one teacher answer and hand it to the session; returns an error message for a bad
    one (which changes nothing)."""
    if len(text) > MAX_TEACHER_MESSAGE:
        return f"message too long ({len(text)} > {MAX_TEACHER_MESSAGE} characters)"
    try:
        message = json.loads(text, parse_constant=_reject_constant)
    except (json.JSONDecodeError, ValueError) as exc:
        return f"not JSON: {exc}"
    if not isinstance(message, dict):
        return "a message must be a JSON object"
    kind = message.get("type")
    if kind not in TEACHER_KINDS:
        return f"type must be one of {', '.join(TEACHER_KINDS)}"
    step = message.get("step")
    if not isinstance(step, int) or isinstance(step, bool):
        return "step must be an integer (the step being answered)"
    method = session.config.method
    wanted = "feedback" if method == "dcoach" else "action"
    if kind not in (wanted, "none"):
        return f"this session's method is {method}: answer with type {wanted!r} (or 'none')"
    t_client = message.get("t")
    if t_client is not None and (not isinstance(t_client, (int, float)) or isinstance(t_client, bool) or not math.isfinite(t_client)):
        return "t must be a finite number (ms since the epoch) or absent"
    erred = message.get("erred", False)
    if not isinstance(erred, bool):
        return "erred must be true, false or absent (whether the answer is a simulated teacher's mistake)"
    h = action = None
    if kind == "feedback":
        h, error = _vector(message, "h", session.action_dim, "sign")
        if error:
            return error
    elif kind == "action":
        action, error = _vector(message, "action", session.action_dim, "unit")
        if error:
            return error
    announced = session.teachers.last_step
    current = announced["step"] if announced is not None else None
    if current is None:
        return "no step has been announced yet"
    if step > current:
        return f"step {step} is in the future (the latest step is {current})"
    answer = {"client": client_id, "source": "scripted", "h": h, "action": action, "t_client": t_client, "erred": erred}
    if session.config.clock == "lockstep":
        if not session.channel.answer(step, **answer):
            return f"step {step} does not await an answer (the session waits on step {current}; each step takes one answer)"
        return None
    if step <= current - REALTIME_WINDOW:
        return f"step {step} is too old (the latest step is {current}; answers apply to the next step taken)"
    if announced.get("evaluating") or kind == "none":
        return None  # an evaluation episode (the policy acts alone) or silence: nothing to apply
    session.channel.submit_next(**answer)
    return None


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


# uvicorn writes its log lines from the event loop: to a stderr nobody reads (a full pipe) that
# write blocks, and with it every request and websocket. Its loggers get a queue instead, and one
# listener thread does the writing (and may block alone).
_LOG_QUEUE: queue.SimpleQueue = queue.SimpleQueue()
_LOG_LISTENER: logging.handlers.QueueListener | None = None
UVICORN_LOGGERS = ("uvicorn", "uvicorn.error", "uvicorn.access")


def _log_through_a_queue() -> None:
    global _LOG_LISTENER
    if _LOG_LISTENER is None:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
        _LOG_LISTENER = logging.handlers.QueueListener(_LOG_QUEUE, handler)
        _LOG_LISTENER.start()
    for name in UVICORN_LOGGERS:
        logger = logging.getLogger(name)
        logger.handlers = [logging.handlers.QueueHandler(_LOG_QUEUE)]
        logger.setLevel(logging.WARNING)
        logger.propagate = False


class ApiServer:
    """uvicorn serving the app from a background thread."""

    def __init__(self, app: FastAPI, *, host: str, port: int) -> None:
        _log_through_a_queue()
        self.server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning", log_config=None,
                                                    ws_max_size=WS_MAX_BYTES))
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
