"""The user study (``studio serve --study``): ``GET /api/study`` and ``POST /api/study/answer``
for the page's questionnaires, ``POST /api/study/pause`` for the experimenter."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request

from studio.api import validation
from studio.api.protocol import MAX_BODY
from studio.core.errors import StudioError

router = APIRouter()


@router.get("/api/study")
def study_state(request: Request) -> dict:
    """The participant's current step of the study protocol, with what the page shows for it."""
    return _runner(request).state()


@router.post("/api/study/answer")
async def study_answer(request: Request) -> dict:
    """Answer the current step: {"phase": "tlx:0", "answer": {...}} (consent {"agree": true}, form {field: value},
    instructions {}, tlx {scale: 0..100 in steps of 5}, preference {"choice": method, "reason": text})."""
    runner = _runner(request)
    phase, answer = await _body(request, validation.study_answer)
    try:
        return runner.answer(phase, answer)
    except StudioError as exc:
        raise HTTPException(status_code=400, detail=str(exc)) from None


@router.post("/api/study/pause")
async def study_pause(request: Request) -> dict:
    """The experimenter pauses or resumes the teaching phase: {"paused": true|false}."""
    runner = _runner(request)
    paused = await _body(request, validation.study_pause)
    try:
        runner.pause(paused)
    except StudioError as exc:
        raise HTTPException(status_code=400, detail=str(exc)) from None
    return runner.state()


def _runner(request: Request):
    runner = getattr(request.app.state.studio, "study_runner", None)
    if runner is None:
        raise HTTPException(status_code=404, detail="this server runs no study (start it with --study NAME --participant ID)")
    return runner


async def _body(request: Request, check):
    """The request's JSON body, as ``check`` (a studio.api.validation check) returns it."""
    raw = await request.body()
    try:
        return check(validation.json_object(raw, MAX_BODY, what="body"))
    except validation.TooLong as exc:
        raise HTTPException(status_code=413, detail=str(exc)) from None
    except validation.BadMessage as exc:
        raise HTTPException(status_code=400, detail=str(exc)) from None
