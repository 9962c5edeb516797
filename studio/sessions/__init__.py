"""Session folders: the recorder that writes them while a session runs (and, later, readers)."""

from studio.sessions.recorder import Recorder as Recorder
from studio.sessions.recorder import new_session_id as new_session_id
