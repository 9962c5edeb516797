"""Session folders: their layout (``folder``), the recorder that writes them while a session runs
(``recorder``), the catalog that reads them (``catalog``) and the exports (``export``: CSV, Minari)."""

from studio.sessions.recorder import Recorder as Recorder
from studio.sessions.recorder import new_session_id as new_session_id
