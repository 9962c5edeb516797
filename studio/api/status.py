"""``GET /api/status``: what the current session is doing, for the page, scripts and tests."""

from __future__ import annotations

import threading

from fastapi import APIRouter, Request

router = APIRouter()


@router.get("/api/status")
def status(request: Request) -> dict:
    """Env, method, step, episode and connected browser tabs of the current session."""
    # reads only what studio.runtime.protocol.Session promises, whichever clock the session runs on
    studio = request.app.state.studio
    session = studio.session
    runner = getattr(studio, "study_runner", None)
    if session is None:  # a study between its teaching phases, before the first
        return {"session": None, "study": runner.state() if runner is not None else None}
    view = session.view
    status = {
        "session": session.id,
        "env": session.config.env,
        "method": session.config.method,
        "clock": session.config.clock,
        "loop_priority": session.loop_priority,
        "step": view.step,
        "episode": view.episode,
        "running": session.running,
        "evaluating": view.evaluating,
        "error": session.error,
        "browsers": sorted(request.app.state.browsers),
        "teachers": session.teachers.clients(),
        "scripted_teacher_state": session.config.allow_scripted_teacher,
        "wm_iterations": session.learner.wm_iterations,
        "learner": session.learner.stats(),
        "prediction_quality": session.prediction_quality,
        "threads": {t.name: t.native_id for t in threading.enumerate()},
    }
    stage = session.stage_info
    if stage is not None:  # with stages: the current one (studio.envs.stages)
        status["stage"] = stage
    course = session.course()
    if course is not None:  # lockstep: the scheduled evaluations, done or waiting
        status.update(course)
    if runner is not None:
        status["study"] = runner.state()
    return status
