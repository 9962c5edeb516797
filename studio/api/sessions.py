"""The recorded sessions, read-only: ``GET /api/sessions``, ``/api/sessions/{id}`` and
``/api/sessions/{id}/files/{name}``. Names are checked by the catalog; nothing outside a session's
folder can be reached."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import FileResponse

from studio.core.errors import StudioError
from studio.sessions.catalog import (
    SessionNotFound,
    effective_status,
    list_files,
    list_sessions,
    read_metadata,
    session_file,
    session_folder,
)

router = APIRouter()


@router.get("/api/sessions")
def sessions(request: Request) -> list[dict]:
    """Every recorded session (id, participant, env, method, steps, status, times), oldest first."""
    return list_sessions(_sessions_root(request))


@router.get("/api/sessions/{session_id}")
def session_detail(request: Request, session_id: str) -> dict:
    """One session's session.json and the names of its files."""
    folder = _or_http_error(lambda: session_folder(_sessions_root(request), session_id))
    metadata = _or_http_error(lambda: read_metadata(folder))
    return {"id": session_id, "status": effective_status(metadata), "metadata": metadata, "files": list_files(folder)}


@router.get("/api/sessions/{session_id}/files/{name:path}")
def session_download(request: Request, session_id: str, name: str) -> FileResponse:
    """Download one file of a session, e.g. episodes.csv or steps/000000.npz (read-only)."""
    path = _or_http_error(lambda: session_file(_sessions_root(request), session_id, name))
    return FileResponse(path, filename=path.name)


def _sessions_root(request: Request) -> Path:
    studio = request.app.state.studio
    return Path(getattr(studio, "sessions_dir", None) or studio.session.config.sessions_dir)


def _or_http_error(read):
    """Run a catalog read; a missing session or file is 404, a bad name 400, with the message."""
    try:
        return read()
    except SessionNotFound as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None
    except StudioError as exc:
        raise HTTPException(status_code=400, detail=str(exc)) from None
