"""``WS /ws/teacher``: a scripted teacher hears every step and answers it (the messages:
``studio.api.protocol.DESCRIPTION``).

```
session's TeacherHub.announce(message)        any thread
  -> deliver(message): loop.call_soon_threadsafe  never blocks the session
  -> outbox (bounded; a slow reader loses its oldest)  -> send_loop -> the client
client frame -> validation.teacher_answer -> _apply -> session.answer: the step check, then its channel
  (lockstep: the step waited on, once; real time: one of the last ANSWER_WINDOW steps, for the next step)
```
"""

from __future__ import annotations

import asyncio
import base64
import json
import time

import cv2
from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from studio.api.access import open_websocket
from studio.api.protocol import OUTBOX, SERVICE_RESTART
from studio.api.validation import BadMessage, TeacherAnswer, frame_text, teacher_answer
from studio.envs import to_uint8
from studio.runtime.feedback import AnswerRefused
from studio.runtime.protocol import Session

router = APIRouter()

RECHECK_SECONDS = 1.0  # how often an idle connection checks that its session is still the current one


@router.websocket("/ws/teacher")
async def teacher(websocket: WebSocket, client: str = "teacher", obs: str = "") -> None:
    """A scripted teacher: step announcements out, answers in."""
    studio = websocket.app.state.studio
    session = await open_websocket(
        websocket, client, obs=obs, busy="no session is running now (a study between its teaching phases); try again shortly"
    )
    if session is None:
        return
    client_id = f"teacher:{client}:{next(websocket.app.state.teacher_numbers)}"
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

    try:
        await websocket.send_json(_hello(session, client_id))
    except (WebSocketDisconnect, RuntimeError):  # gone before its hello
        return
    session.teachers.join(client_id, deliver)
    session.recorder.event({"type": "connect", "client": client_id, "wall": time.time()})
    sender = asyncio.create_task(send_loop())
    received = None
    try:
        while True:
            if received is None:
                received = asyncio.create_task(websocket.receive())
            done, _ = await asyncio.wait({received, sender}, timeout=RECHECK_SECONDS, return_when=asyncio.FIRST_COMPLETED)
            if sender in done:
                break  # the client went away while we were sending
            if received not in done:
                if studio.session is not session:  # a new session replaced this one: reconnect to it
                    await websocket.close(code=SERVICE_RESTART)
                    break
                continue
            frame, received = received.result(), None
            if frame["type"] == "websocket.disconnect":
                break
            try:
                _apply(session, client_id, teacher_answer(frame_text(frame), method=session.config.method, action_dim=session.action_dim))
            except BadMessage as exc:
                offer({"type": "error", "message": str(exc), "step": session.step})
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        session.teachers.leave(client_id)
        for task in (sender, received):
            if task is not None:
                task.cancel()
        await asyncio.gather(*(t for t in (sender, received) if t is not None), return_exceptions=True)
        session.recorder.event({"type": "disconnect", "client": client_id, "wall": time.time()})


def _hello(session: Session, client_id: str) -> dict:
    config = session.config
    return {
        "type": "hello",
        "client": client_id,
        "session": session.id,
        "env": config.env,
        "method": config.method,
        "action_dim": session.action_dim,
        "clock": config.clock,
        "episode_steps": config.episode_steps,
        "state": config.allow_scripted_teacher,
        "step": session.step,
        "seed": config.seed,
        "steps": config.steps,
    }


def _apply(session: Session, client_id: str, answer: TeacherAnswer) -> None:
    """Hand a well-formed answer to the session (``Session.answer``: it says whether the step may
    be answered now); BadMessage with its reason if not (and nothing changes)."""
    announced = session.teachers.last_step
    if announced is None:
        raise BadMessage("no step has been announced yet")
    if answer.step > announced["step"]:  # on either clock
        raise BadMessage(f"step {answer.step} is in the future (the latest step is {announced['step']})")
    try:
        session.answer(
            answer.step,
            announced,
            client=client_id,
            source="scripted",
            h=answer.h,
            action=answer.action,
            t_client=answer.t_client,
            erred=answer.erred,
        )
    except AnswerRefused as exc:
        raise BadMessage(str(exc)) from None


def _encode(message: dict, *, png: bool) -> str:
    """A hub message as JSON text; the observation (private ``_obs``) as a PNG only if asked for."""
    out = {k: v for k, v in message.items() if k != "_obs"}
    if png and message.get("_obs") is not None:
        ok, data = cv2.imencode(".png", to_uint8(message["_obs"]))
        if ok:
            out["obs_png"] = base64.b64encode(data.tobytes()).decode()
    return json.dumps(out)
