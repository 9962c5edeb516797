"""One constructor for every learning rule, by name."""

from __future__ import annotations

import numpy as np

from studio.core.config import DCoachConfig, ImitationConfig
from studio.learners.base import Learner
from studio.learners.bdcoach import BDCoach
from studio.learners.dagger import DAgger
from studio.learners.dcoach import DCoach
from studio.learners.hg_dagger import HGDAgger
from studio.model import Network


def make_learner(
    method: str,
    *,
    network: Network,
    dcoach: DCoachConfig,
    imitation: ImitationConfig,
    history: int,
    rng: np.random.Generator,
    feature_refresh: int = 0,
    rest_after: int = 0,
) -> Learner:
    if method in ("dcoach", "bdcoach"):
        rule = BDCoach if method == "bdcoach" else DCoach
        return rule(network=network, config=dcoach, history=history, rng=rng, feature_refresh=feature_refresh, rest_after=rest_after)
    rule = {"hg_dagger": HGDAgger, "dagger": DAgger}[method]
    return rule(network=network, config=imitation, history=history, rng=rng, feature_refresh=feature_refresh, rest_after=rest_after)
