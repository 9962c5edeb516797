"""User code named on the command line: ``--env module:EnvName-v0`` and ``--oracle module:function``.

The ``studio`` command is a console script, so Python puts the script's folder (``.venv/bin``) on
``sys.path``, not the folder you run it from. A module written next to your experiment would not be
found; ``import_user_module`` looks in the working directory first, as ``python -m`` would.
"""

from __future__ import annotations

import importlib
import os
import sys
from types import ModuleType


def import_user_module(name: str) -> ModuleType:
    """Import ``name`` with the working directory on ``sys.path`` (any error is the caller's to report)."""
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.insert(0, cwd)
    return importlib.import_module(name)
