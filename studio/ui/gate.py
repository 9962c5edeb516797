"""The page port's door: viser's server, with the Host, Origin and page-secret checks of
``studio.api.access.Doors`` in front of everything it serves.

viser (1.1) serves its page and its websocket from one ``websockets.asyncio.server.serve`` call
and offers no hook for either check: it hands ``serve`` a ``process_request`` that serves the page
and lets every websocket upgrade through. So the server is built while ``serve`` is wrapped: the
wrapper puts ``_check`` in front of viser's own ``process_request``, and a request ``_check``
refuses gets a plain 400/401/403 and never reaches viser. The wrapping lasts only while
``ViserServer`` starts its server (its constructor waits for that) and is serialised by a lock, so
nothing else in the process sees it. The clean fix belongs upstream (an ``origins=`` or
``process_request`` option on ``ViserServer``); until then this is the one place that knows, and
also the one place that sends the page script (``run_script_in_every_page``: viser has no public
call for a script every page runs).

viser's page script opens its websocket on ``/`` with no query string, so the page secret is
checked on the page itself (``GET /``, ``/index.html``), and the websocket on Host and Origin: a
browser always sends its page's Origin on a websocket, so only the studio's own page gets one.
"""

from __future__ import annotations

import hmac
import http
import threading
from urllib.parse import parse_qs, urlsplit

import viser
import websockets.asyncio.server as ws_server
from websockets.datastructures import Headers
from websockets.http11 import Response

from studio.api.access import Doors

PAGE_PATHS = ("/", "/index.html")
_BUILDING = threading.Lock()


def _refused(status: http.HTTPStatus, message: str) -> Response:
    body = (message + "\n").encode()
    return Response(
        status.value, status.phrase, Headers({"Content-Type": "text/plain; charset=utf-8", "Content-Length": str(len(body))}), body
    )


def _check(doors: Doors, request) -> Response | None:
    """The refusal of ``request`` (a websockets Request) or None where it may go on to viser."""
    headers = request.headers
    host = headers.get("Host")
    message = doors.host_refusal(host)
    if message is not None:
        doors.log_once("host", host or "", message)
        return _refused(http.HTTPStatus.BAD_REQUEST, message)
    if headers.get("Upgrade", "").lower() == "websocket":
        origin = headers.get("Origin")
        message = doors.origin_refusal(origin)
        if message is not None:
            doors.log_once("origin", origin, message)
            return _refused(http.HTTPStatus.FORBIDDEN, message)
        return None
    url = urlsplit(request.path)
    if doors.page_token is not None and url.path in PAGE_PATHS:
        offered = parse_qs(url.query).get("token", [None])[0]
        if offered is None or not hmac.compare_digest(offered.encode(), doors.page_token.encode()):
            message = "studio: this page needs its key: open the address `studio serve` printed in the terminal (it ends in ?token=...)"
            doors.log_once("secret", "page", message)
            return _refused(http.HTTPStatus.UNAUTHORIZED, message)
    return None


def run_script_in_every_page(server: viser.ViserServer, source: str) -> None:
    """Run ``source`` in every page of ``server``, open now or later (a persistent message). viser has
    no public call for it: like the checks above, this reaches past its API, here and nowhere else."""
    from viser import _messages

    server._websock_server.queue_message(_messages.RunJavascriptMessage(source=source))


def viser_server(*, host: str, port: int, doors: Doors) -> viser.ViserServer:
    """A started ViserServer on host:port whose every request passes ``doors`` first."""
    original = ws_server.serve

    class GatedServe(original):
        def __init__(self, handler, *args, process_request=None, **kwargs):
            def process(connection, request):
                refusal = _check(doors, request)
                if refusal is not None:
                    return refusal
                return process_request(connection, request) if process_request is not None else None

            super().__init__(handler, *args, process_request=process, **kwargs)

    with _BUILDING:
        ws_server.serve = GatedServe
        try:
            return viser.ViserServer(host=host, port=port, verbose=False)
        finally:
            ws_server.serve = original
