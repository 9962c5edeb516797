"""The API server of `studio serve` (FastAPI on uvicorn): status, the browser key channel, and
(later) the teacher websocket and session downloads."""

from studio.api.app import ApiServer as ApiServer
from studio.api.app import create_app as create_app
