"""How the learner splits its time between the policy and the world model: one rule for
`studio serve` (measured seconds) and `studio simulate` (the cost table of studio/config.py).

The rule: the policy comes first, because a correction should reach the agent at once. Each
correction's own update always runs; replay updates (D-COACH's mini-batches) run while the
policy's share of the learner's recent time is at most ``policy_share``, and are declined
(counted) beyond it. Everything else goes to the world model. "Recent" is an exponential window
of ``horizon`` seconds, so a burst of corrections cannot starve the world model for long, and
a quiet spell does not bank policy time for later.
"""

from __future__ import annotations

import math

POLICY, WORLD_MODEL, OTHER = "policy", "world_model", "other"


class TimeSplit:
    """Recent learner time by kind, decayed with a ``horizon``-second time constant.

    Args:
        policy_share: the most of the learner's recent time that replay updates may take.
        horizon: seconds of the exponential window.
    """

    def __init__(self, policy_share: float, horizon: float = 10.0) -> None:
        if not 0 < policy_share <= 1:
            raise ValueError(f"policy_share must be in (0, 1], got {policy_share}")
        self.policy_share = policy_share
        self.horizon = horizon
        self.recent = {POLICY: 0.0, WORLD_MODEL: 0.0, OTHER: 0.0}
        self._now: float | None = None

    def charge(self, kind: str, seconds: float, now: float) -> None:
        """``seconds`` of learner time spent on ``kind``, ending at time ``now``."""
        if self._now is not None and now > self._now:
            keep = math.exp(-(now - self._now) / self.horizon)
            for key in self.recent:
                self.recent[key] *= keep
        self._now = now if self._now is None else max(self._now, now)
        self.recent[kind] += seconds

    def may_replay(self) -> bool:
        total = sum(self.recent.values())
        return total <= 0 or self.recent[POLICY] <= self.policy_share * total
