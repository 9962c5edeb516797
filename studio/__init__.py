"""studio: teach an agent to control a system from camera frames, by correcting it now and then.

Implements "Interactive Learning of Temporal Features for Control" (Perez-Dattari et al., 2020):
an LSTM world model learns temporal features by predicting the next frame while a small policy
on top of it is shaped by D-COACH corrections.
"""

from studio.core.errors import StudioError as StudioError

__version__ = "0.1.0"
