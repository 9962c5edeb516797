"""The API's FastAPI app, assembled from its routers (the protocol: ``studio.api.protocol``).

| module | what it serves |
|---|---|
| ``status`` | ``GET /api/status`` |
| ``sessions`` | ``GET /api/sessions``, ``/api/sessions/{id}``, ``/api/sessions/{id}/files/{name}`` (read-only) |
| ``study`` | ``GET /api/study``, ``POST /api/study/answer``, ``POST /api/study/pause`` |
| ``teacher_socket`` | ``WS /ws/teacher`` (scripted teachers) |
| ``browser_socket`` | ``WS /ws/browser`` (the page script's keys and buttons) |
| ``frames_socket`` | ``WS /ws/frames`` (the live frames the page draws) |

Every request passes ``access.DoorCheck`` first (its Host, its Origin, its secret); every client
message is checked in ``validation``; uvicorn and the logging are in ``server``. The routers read
what they serve from ``app.state``: ``studio`` (the running StudioApp or HeadlessStudio), ``doors``,
``browsers`` (the connected tabs) and ``teacher_numbers``.
"""

from __future__ import annotations

import itertools

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware

from studio.api import browser_socket, frames_socket, sessions, status, study, teacher_socket
from studio.api.access import DoorCheck, Doors
from studio.api.protocol import DESCRIPTION

ROUTERS = (status.router, study.router, sessions.router, teacher_socket.router, browser_socket.router, frames_socket.router)


def create_app(studio, doors: Doors | None = None) -> FastAPI:
    """``studio``: the running StudioApp or HeadlessStudio: its ``session`` (a studio.runtime.protocol.Session,
    None between a study's sessions), ``study_runner`` and ``sessions_dir`` where it has them.
    ``doors``: who may use it (``studio.api.access``; default: loopback names, no page, no secret).
    The page's origins may also call it from the page script (CORS)."""
    doors = doors if doors is not None else Doors.for_server(page_secret=False)
    app = FastAPI(title="studio API", description=DESCRIPTION)
    app.state.studio = studio
    app.state.doors = doors
    app.state.browsers = set()
    app.state.teacher_numbers = itertools.count(1)
    if doors.origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=sorted(doors.origins),
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "Content-Type"],
        )
    app.add_middleware(DoorCheck, doors=doors)  # added last, so it runs first: nothing passes it unchecked
    for router in ROUTERS:
        app.include_router(router)
    return app
