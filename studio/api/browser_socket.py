"""``WS /ws/browser``: the page script's key and button presses and releases (the messages:
``studio.api.protocol.DESCRIPTION``; the script: ``studio/web_assets/studio.js``).

A press starts a hold in the session's FeedbackChannel, which gives feedback every step until the
release; a closed connection releases everything its tab held.
"""

from __future__ import annotations

import asyncio
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from studio.api.access import open_websocket
from studio.api.validation import BadMessage, BrowserMessage, browser_message, frame_text
from studio.runtime.keys import Control
from studio.runtime.protocol import Session

router = APIRouter()

RECHECK_SECONDS = 0.5  # how often an idle connection checks whether the page's controls changed


@router.websocket("/ws/browser")
async def browser(websocket: WebSocket, client: str = "") -> None:
    """A browser tab: the session's controls out, presses and releases in."""
    studio = websocket.app.state.studio
    session = await open_websocket(websocket, client, busy="no session is running now; try again shortly")
    if session is None:
        return
    browsers = websocket.app.state.browsers
    client_id = f"browser:{client}"
    browsers.add(client_id)
    session.recorder.event({"type": "connect", "client": client_id, "wall": time.time()})
    sent_controls = None
    received = None  # one receive at a time, never cancelled: a frame that arrives is always read
    try:
        while True:
            controls = _page_controls(studio.session)
            if controls != sent_controls:
                await websocket.send_json({"type": "controls", **controls})
                sent_controls = controls
            if received is None:
                received = asyncio.create_task(websocket.receive())
            done, _ = await asyncio.wait({received}, timeout=RECHECK_SECONDS)
            if not done:
                continue
            frame, received = received.result(), None
            if frame["type"] == "websocket.disconnect":
                break
            session = studio.session
            by_key = session.controls.by_key if session is not None else {}
            try:
                message = browser_message(frame_text(frame), controls=by_key)
            except BadMessage as exc:
                await websocket.send_json({"type": "error", "message": str(exc)})
                continue
            if message.kind == "undo":
                session.undo(client=client_id)
                continue
            _apply(session, client_id, message, by_key[message.control])
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        if received is not None:
            received.cancel()
            await asyncio.gather(received, return_exceptions=True)
        browsers.discard(client_id)
        session = studio.session
        if session is not None:
            session.channel.release_client(client_id)
            session.recorder.event({"type": "disconnect", "client": client_id, "wall": time.time()})


def _page_controls(session: Session | None) -> dict:
    """The ``controls`` message's content: the session's keys and buttons (none between a study's sessions)."""
    return session.controls.for_page() if session is not None else {"keys": {}, "buttons": {}, "method": None}


def _apply(session: Session, client_id: str, message: BrowserMessage, control: Control) -> None:
    """Start or end a hold of ``control`` and record it."""
    if message.kind == "press":
        session.channel.press(
            client=client_id,
            control=message.control,
            source=message.source,
            t_client=message.t_client,
            **control.feedback(session.config.method),
        )
    else:
        session.channel.release(client=client_id, control=message.control)
    session.recorder.event(
        {
            "type": message.kind,
            "client": client_id,
            "control": message.control,
            "source": message.source,
            "t_client": message.t_client,
            "t_server": time.time(),
            "step": session.view.step,
        }
    )
