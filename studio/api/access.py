"""Who may use the API: the token check shared by the HTTP middleware and the websockets, and the
opening of a websocket (token, query parameters, a running session) that both handlers share."""

from __future__ import annotations

import hmac

from fastapi import WebSocket, WebSocketDisconnect

from studio.api.protocol import POLICY_VIOLATION, TRY_AGAIN_LATER
from studio.api.validation import BadMessage, client_name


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


async def open_websocket(websocket: WebSocket, client: str, *, obs: str = "", busy: str):
    """Accept ``websocket`` if it may be used now and return the current session; otherwise refuse
    or close it, saying why, and return None.

    A wrong token is refused before the handshake completes (403); a bad query parameter and no
    running session (``busy``: what to tell the client then) get an ``error`` and a close code."""
    if not token_matches(websocket.app.state.token, websocket.headers, websocket.query_params):
        await websocket.close(code=POLICY_VIOLATION)
        return None
    await websocket.accept()
    try:
        client_name(client, obs=obs)
    except BadMessage as exc:
        return await _close(websocket, str(exc), POLICY_VIOLATION)
    session = websocket.app.state.studio.session
    if session is None:
        return await _close(websocket, busy, TRY_AGAIN_LATER)
    return session


async def _close(websocket: WebSocket, message: str, code: int) -> None:
    try:
        await websocket.send_json({"type": "error", "message": message})
        await websocket.close(code=code)
    except (WebSocketDisconnect, RuntimeError):  # the client has gone already
        pass
