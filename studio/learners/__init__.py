"""Learning rules on one small interface, and the world-model trainer they share.

The names below load on first use, so that ``studio.learners.schedule`` (the learner's time split and
its cost table, which the configs read) can be imported without torch.
"""

import importlib

_NAMES = {
    "Learner": "studio.learners.base",
    "PolicyStep": "studio.learners.base",
    "DAgger": "studio.learners.dagger",
    "DCoach": "studio.learners.dcoach",
    "corrected_action": "studio.learners.dcoach",
    "make_learner": "studio.learners.factory",
    "HGDAgger": "studio.learners.hg_dagger",
    "WorldModelTrainer": "studio.learners.world_model",
}

__all__ = sorted(_NAMES)


def __getattr__(name: str):
    if name not in _NAMES:
        raise AttributeError(f"module 'studio.learners' has no attribute {name!r}")
    return getattr(importlib.import_module(_NAMES[name]), name)
