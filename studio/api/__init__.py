"""The API server of `studio serve` (FastAPI on uvicorn): status, the recorded sessions, the study,
the teacher and browser websockets. The wire protocol is described once, in ``studio.api.protocol``."""

from studio.api.app import create_app as create_app
from studio.api.server import ApiServer as ApiServer
