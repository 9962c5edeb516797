"""The API's FastAPI app, assembled from its routers (the protocol: ``studio.api.protocol``).

| module | what it serves |
|---|---|
| ``status`` | ``GET /api/status`` |
| ``sessions`` | ``GET /api/sessions``, ``/api/sessions/{id}``, ``/api/sessions/{id}/files/{name}`` (read-only) |
| ``study`` | ``GET /api/study``, ``POST /api/study/answer``, ``POST /api/study/pause`` |
| ``teacher_socket`` | ``WS /ws/teacher`` (scripted teachers) |
| ``browser_socket`` | ``WS /ws/browser`` (the page script's keys and buttons) |
| ``frames_socket`` | ``WS /ws/frames`` (the live frames the page draws) |

Every client message is checked in ``validation``; the token in ``access``; uvicorn and the
logging in ``server``. The routers read what they serve from ``app.state``: ``studio`` (the
running StudioApp or HeadlessStudio), ``token``, ``browsers`` (the connected tabs) and
``teacher_numbers``.
"""

from __future__ import annotations

import itertools

from fastapi import FastAPI, Request
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse

from studio.api import browser_socket, frames_socket, sessions, status, study, teacher_socket
from studio.api.access import token_matches
from studio.api.protocol import DESCRIPTION

ROUTERS = (status.router, study.router, sessions.router, teacher_socket.router, browser_socket.router,
           frames_socket.router)


def create_app(studio, token: str | None = None, page_origins: list[str] | None = None) -> FastAPI:
    """``studio``: the running StudioApp or HeadlessStudio: its ``session`` (a studio.runtime.protocol.Session,
    None between a study's sessions), ``study_runner`` and ``sessions_dir`` where it has them.
    With a ``token``, every HTTP request and websocket must present it (401 / a refused handshake).
    ``page_origins``: the browser UI's addresses, whose page script may call the API (CORS)."""
    app = FastAPI(title="studio API", description=DESCRIPTION)
    app.state.studio = studio
    app.state.token = token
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
    for router in ROUTERS:
        app.include_router(router)
    return app
