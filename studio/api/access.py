"""Who may use the studio's two ports: the Host names they answer to, the web origins whose pages may
open their websockets, and the two secrets (``Doors``); the ASGI check in front of the API
(``DoorCheck``); and the opening of a websocket that the API's handlers share.

What each request must show (docs/security.md says why):

| request | Host | Origin, where it has one | secret |
|---|---|---|---|
| anything, either port | one of ``Doors.hosts`` | one of ``Doors.origins`` | |
| the page (``GET /`` on the page port) | | | the page secret (``?token=``) |
| ``WS /ws/browser``, ``WS /ws/frames`` | | | the page secret |
| an API request with an Origin (the page's own) | | | the page secret |
| anything else (a script: ``studio teach``, curl) | | | ``--token``, where one is set |

A request without an Origin header is not from a web page (browsers always send one on
websockets and on cross-origin requests), so a script on this machine keeps working without the
page secret; a page on another origin, or a DNS-rebinding page (whose Host is its own name), is
refused before it reaches a handler. With ``--token`` the page secret is that token, and every
request needs it.
"""

from __future__ import annotations

import hmac
import logging
import secrets
import socket
from dataclasses import dataclass, field

from fastapi import WebSocket, WebSocketDisconnect

from studio.api.protocol import POLICY_VIOLATION, TRY_AGAIN_LATER
from studio.api.validation import BadMessage, client_name

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
WILDCARD_HOSTS = ("0.0.0.0", "::", "")
PAGE_DOORS = ("/ws/browser", "/ws/frames")

_LOG = logging.getLogger("studio.api.access")


def host_name(header: str | None) -> str | None:
    """The name in a Host header, without its port and lowercased: ``[::1]:8080`` -> ``::1``."""
    if not header:
        return None
    header = header.strip().lower()
    if header.startswith("["):
        name, bracket, _ = header[1:].partition("]")
        return name if bracket else None
    name = header.rsplit(":", 1)[0] if header.count(":") == 1 else header
    return name.rstrip(".") or None


def _origin(host: str, port: int) -> str:
    return f"http://[{host}]:{port}" if ":" in host else f"http://{host}:{port}"


def _normal_origin(origin: str) -> str:
    return origin.strip().rstrip("/").lower()


def _own_names() -> set[str]:
    """This machine's host name and its addresses: what a client on the network calls a wildcard server."""
    names = {socket.gethostname().lower(), socket.getfqdn().lower()}
    try:
        names |= {info[4][0] for info in socket.getaddrinfo(socket.gethostname(), None)}
    except OSError:
        pass
    return names


def token_matches(expected: str | None, headers, query) -> bool:
    """``expected`` None: anything passes. Else ``Authorization: Bearer <token>`` or ``?token=<token>``
    must match (compared in constant time)."""
    if expected is None:
        return True
    offered = query.get("token")
    authorization = headers.get("authorization", "")
    if authorization.lower().startswith("bearer "):
        offered = authorization[7:].strip()
    return offered is not None and hmac.compare_digest(offered.encode(), expected.encode())


@dataclass
class Doors:
    """The server's names, the origins of its page, and its secrets.

    Args:
        hosts: the names a Host header may carry (lowercased, no port).
        origins: the web origins whose pages may call the API and open websockets on either port.
        page_token: the secret in the page's URL, which the page's own doors need (None: none needed,
            as for `studio replay`, which has no API).
        token: ``--token``: every request to the API needs it (and it is then the page secret too).
    """

    hosts: frozenset[str]
    origins: frozenset[str]
    page_token: str | None = None
    token: str | None = None
    _logged: set = field(default_factory=set, repr=False, compare=False)

    @classmethod
    def for_server(
        cls,
        *,
        host: str = "127.0.0.1",
        page_port: int | None = None,
        allow_hosts=(),
        allow_origins=(),
        token: str | None = None,
        page_secret: bool = True,
    ) -> Doors:
        """The doors of a server bound to ``host`` whose page is on ``page_port`` (on loopback).

        Its names are the loopback names, ``host`` itself (for a wildcard host: this machine's name
        and addresses) and ``allow_hosts``; its origins are the page's on each of those names, and
        ``allow_origins``. Without a ``token`` a fresh page secret is drawn (``page_secret``)."""
        names = set(LOOPBACK_NAMES) | {h.lower() for h in allow_hosts}
        if host in WILDCARD_HOSTS:
            names |= _own_names()
        else:
            names.add(host.lower())
        origins = {_origin(name, page_port) for name in names} if page_port is not None else set()
        origins |= {_normal_origin(o) for o in allow_origins}
        page_token = token if token is not None else (secrets.token_urlsafe(18) if page_secret else None)
        return cls(hosts=frozenset(names), origins=frozenset(origins), page_token=page_token, token=token)

    def host_refusal(self, host_header: str | None) -> str | None:
        """Why a request with this Host header is refused, or None where it may go on."""
        if host_name(host_header) in self.hosts:
            return None
        return (
            f"studio: the Host {host_header or '(none)'} is not one of this server's names; start `studio serve` "
            "with --allow-host NAME to answer to another name"
        )

    def origin_refusal(self, origin: str | None) -> str | None:
        """Why a request from a page on ``origin`` is refused (None: no Origin, not a page, or the studio's own)."""
        if origin is None or _normal_origin(origin) in self.origins:
            return None
        return (
            f"studio: a page on {origin} may not use this studio; only its own page may (start `studio serve` "
            "with --allow-origin URL for a page elsewhere)"
        )

    def secret_refusal(self, path: str, headers, query) -> str | None:
        """Why the request for ``path`` lacks the secret it needs, or None."""
        page_door = path in PAGE_DOORS or headers.get("origin") is not None
        expected = self.page_token if page_door else self.token
        if token_matches(expected, headers, query):
            return None
        if page_door and self.token is None:
            return (
                "studio: missing or wrong page key: open the address `studio serve` printed (it ends in ?token=...); "
                "a script sends the same ?token="
            )
        return "studio: missing or wrong token: send 'Authorization: Bearer <token>' or ?token=<token>"

    def log_once(self, kind: str, detail: str, message: str) -> None:
        """One warning per kind of refusal and asker, however often it knocks."""
        if (kind, detail) not in self._logged:
            self._logged.add((kind, detail))
            _LOG.warning("%s (refused; further ones are not logged)", message)


class DoorCheck:
    """ASGI middleware in front of every route of the API: a foreign Host (400) or Origin (403), or a
    missing secret (401), is refused with a plain message before any handler runs; a websocket so
    refused gets the same status instead of its handshake."""

    def __init__(self, app, doors: Doors) -> None:
        self.app, self.doors = app, doors

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        from starlette.datastructures import Headers, QueryParams

        headers = Headers(scope=scope)
        refusal = self._refusal(scope, headers, QueryParams(scope.get("query_string", b"")))
        if refusal is None:
            return await self.app(scope, receive, send)
        status, message = refusal
        body = (message + "\n").encode()
        response_headers = [(b"content-type", b"text/plain; charset=utf-8"), (b"content-length", str(len(body)).encode())]
        if status == 401:
            response_headers.append((b"www-authenticate", b"Bearer"))
        if scope["type"] == "http":
            await send({"type": "http.response.start", "status": status, "headers": response_headers})
            await send({"type": "http.response.body", "body": body})
        elif "websocket.http.response" in scope.get("extensions", {}):
            await send({"type": "websocket.http.response.start", "status": status, "headers": response_headers})
            await send({"type": "websocket.http.response.body", "body": body})
        else:  # a server without the extension answers 403
            await send({"type": "websocket.close", "code": POLICY_VIOLATION})

    def _refusal(self, scope, headers, query) -> tuple[int, str] | None:
        doors, method = self.doors, scope.get("method")
        host = headers.get("host")
        message = doors.host_refusal(host)
        if message is not None:
            doors.log_once("host", host or "", message)
            return 400, message
        origin = headers.get("origin")
        message = doors.origin_refusal(origin)
        if message is not None:
            doors.log_once("origin", origin, message)
            return 403, message
        if method == "OPTIONS":  # a CORS preflight carries no secret; the CORS middleware answers it
            return None
        message = doors.secret_refusal(scope["path"], headers, query)
        if message is not None:
            doors.log_once("secret", scope["path"], message)
            return 401, message
        return None


async def open_websocket(websocket: WebSocket, client: str, *, obs: str = "", busy: str):
    """Accept ``websocket`` and return the current session; otherwise close it, saying why, and
    return None. (Its Host, Origin and secret were checked by ``DoorCheck`` before it got here.)

    A bad query parameter and no running session (``busy``: what to tell the client then) get an
    ``error`` and a close code."""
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
