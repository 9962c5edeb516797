"""DAgger (docs/method.md): the teacher labels every step.

Every step adds (history, a_teacher) to D. The executed action is the teacher's with probability
beta = exp(-beta_decay * t), else the agent's, so the agent gradually takes over the states it
visits itself. Training is HG-DAgger's: SGD (or Adam) on D after each episode. Only sensible with a
simulated teacher, which can answer every step.
"""

from __future__ import annotations

import numpy as np

from studio.learners.hg_dagger import HGDAgger


class DAgger(HGDAgger):
    """HG-DAgger's dataset and training, with a label on every step and a decaying mixture.

    The mixture is the acting side's (``studio.runtime.step.Driver``); it draws from the generator
    kept here (saved with the rule), so the control loop may draw while a learner thread samples
    mini-batches.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.mix_rng = np.random.default_rng(self.rng.integers(2**63))
