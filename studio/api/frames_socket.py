"""``WS /ws/frames``: the studio's live frames for the page script (``studio/web_assets/studio.js``).

Each message is one binary packet of ``studio.ui.frames``: the scene as JPEG and the network's input
and predicted frames as raw gray pixels, as of one step. Only the newest packet is sent: a tab that
falls behind skips frames and never holds up the control loop or another tab. The client sends
nothing; the connection ends when it closes. A server without the browser UI (``--no-browser-ui``)
has no frames and closes the connection, saying so.
"""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

router = APIRouter()

WAIT_SECONDS = 0.5  # how often a connection with no new frame checks that its client is still there
NO_FRAMES = 1003  # "unsupported data": this server publishes no frames


@router.websocket("/ws/frames")
async def frames(websocket: WebSocket) -> None:
    """The newest frame packet each time one is published (its secret was checked by ``access.DoorCheck``)."""
    await websocket.accept()
    hub = getattr(websocket.app.state.studio, "frames", None)
    if hub is None:
        await websocket.send_json({"type": "error", "message": "this server has no browser UI, so no frames"})
        await websocket.close(code=NO_FRAMES)
        return
    gone = asyncio.create_task(_until_closed(websocket))
    version = 0
    try:
        while not gone.done():
            latest = await hub.next(version, WAIT_SECONDS)
            if latest is None:
                continue
            version, packet = latest
            await websocket.send_bytes(packet)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        gone.cancel()
        await asyncio.gather(gone, return_exceptions=True)


async def _until_closed(websocket: WebSocket) -> None:
    """Read (and ignore) what the client sends until it disconnects."""
    while True:
        message = await websocket.receive()
        if message["type"] == "websocket.disconnect":
            return
