"""uvicorn serving the API from a background thread, with logging that never blocks its event loop.

uvicorn writes its log lines from the event loop: to a stderr nobody reads (a full pipe) that
write blocks, and with it every request and websocket. Its loggers, FastAPI's and the API's own
(``studio.api`` and below) get a queue instead, and one listener thread does the writing (and
may block alone).

Client input never logs a traceback: the API's handlers answer bad frames themselves, and the
few that uvicorn refuses before they reach the app (a text frame that is not UTF-8: closed with
1007, as RFC 6455 requires) keep their one log line without uvicorn's traceback.
"""

from __future__ import annotations

import logging
import logging.handlers
import queue
import sys
import threading
import time

import uvicorn
from fastapi import FastAPI

from studio.api.protocol import WS_MAX_BYTES
from studio.core.threads import LOOP_RT_PRIORITY, realtime_thread_priority

API_RT_PRIORITY = LOOP_RT_PRIORITY - 1

API_LOGGERS = ("uvicorn", "uvicorn.error", "uvicorn.access", "fastapi", "studio.api")
CLIENT_INPUT_ERRORS = ("Invalid UTF-8 sequence received from client.",)  # uvicorn's messages, logged with a traceback
_LOG_QUEUE: queue.SimpleQueue = queue.SimpleQueue()
_LOG_LISTENER: logging.handlers.QueueListener | None = None


class _NoTracebackForClientInput(logging.Filter):
    """Drops the traceback from uvicorn's records about a client's bad frames (the line stays)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and record.msg in CLIENT_INPUT_ERRORS:
            record.exc_info = record.exc_text = None
        return True


_CLIENT_INPUT_FILTER = _NoTracebackForClientInput()


def log_through_a_queue() -> None:
    """Route every logger in API_LOGGERS through the queue (once per process; idempotent)."""
    global _LOG_LISTENER
    if _LOG_LISTENER is None:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
        _LOG_LISTENER = logging.handlers.QueueListener(_LOG_QUEUE, handler)
        _LOG_LISTENER.start()
    for name in API_LOGGERS:
        logger = logging.getLogger(name)
        logger.handlers = [logging.handlers.QueueHandler(_LOG_QUEUE)]
        logger.filters = [_CLIENT_INPUT_FILTER]
        logger.setLevel(logging.WARNING)
        logger.propagate = False


class ApiServer:
    """uvicorn serving the app from a background thread."""

    def __init__(self, app: FastAPI, *, host: str, port: int, realtime: bool = False) -> None:
        log_through_a_queue()
        self.server = uvicorn.Server(
            uvicorn.Config(app, host=host, port=port, log_level="warning", log_config=None, ws_max_size=WS_MAX_BYTES)
        )
        self.realtime = realtime
        self._thread = threading.Thread(target=self._run, name="api", daemon=True)

    def _run(self) -> None:
        # realtime: the event loop that reads the page's key presses gets a core the moment one arrives,
        # one step below the control loop (synchronous endpoints run in worker threads at normal priority)
        if self.realtime:
            realtime_thread_priority(API_RT_PRIORITY)
        self.server.run()

    def start(self, timeout: float = 10.0) -> None:
        self._thread.start()
        deadline = time.monotonic() + timeout
        while not self.server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the API server did not start (is the port in use?)")
            time.sleep(0.02)

    def stop(self) -> None:
        self.server.should_exit = True
        self._thread.join(timeout=10)
