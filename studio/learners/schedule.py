"""How the learner splits its time between the policy and the world model: one rule for
`studio serve` (measured seconds) and `studio simulate` (the cost table of studio/config.py).

The rule: the policy comes first, because a correction should reach the agent at once. Each
correction's own update always runs; replay updates (D-COACH's mini-batches) run while the
policy's share of the learner's recent time is at most ``policy_share``, and are declined
(counted) beyond it. Everything else goes to the world model. "Recent" is an exponential window
of ``horizon`` seconds, so a burst of corrections cannot starve the world model for long, and
a quiet spell does not bank policy time for later.

A share of the learner's time is not enough where the learner gets little of a core (another
program busy beside it): each update's cost stays while the time to spend shrinks, so the same
share leaves the world model a fraction of its iterations (0.12-0.23 per step beside a CPU-bound
program on 2 cores, docs/history/learner-budget.md). So replays also wait while the world model's recent rate is
below ``wm_floor`` iterations per step, counted over the steps on which it could train.
"""

from __future__ import annotations

import math

POLICY, WORLD_MODEL, OTHER = "policy", "world_model", "other"


class TimeSplit:
    """Recent learner time by kind, decayed with a ``horizon``-second time constant.

    Args:
        policy_share: the most of the learner's recent time that replay updates may take.
        horizon: seconds of the exponential window.
        wm_floor: replays wait while the world model's recent iterations per step are below this
            (0: never).
    """

    def __init__(self, policy_share: float, horizon: float = 10.0, wm_floor: float = 0.0) -> None:
        if not 0 < policy_share <= 1:
            raise ValueError(f"policy_share must be in (0, 1], got {policy_share}")
        if not (math.isfinite(wm_floor) and wm_floor >= 0):
            raise ValueError(f"wm_floor must be a number >= 0, got {wm_floor}")
        self.policy_share = policy_share
        self.horizon = horizon
        self.wm_floor = wm_floor
        self.recent = {POLICY: 0.0, WORLD_MODEL: 0.0, OTHER: 0.0}
        self.recent_steps = 0.0  # steps on which the world model could train, decayed like ``recent``
        self.recent_iterations = 0.0
        self._now: float | None = None

    def _decay(self, now: float) -> None:
        if self._now is not None and now > self._now:
            keep = math.exp(-(now - self._now) / self.horizon)
            for key in self.recent:
                self.recent[key] *= keep
            self.recent_steps *= keep
            self.recent_iterations *= keep
        self._now = now if self._now is None else max(self._now, now)

    def charge(self, kind: str, seconds: float, now: float) -> None:
        """``seconds`` of learner time spent on ``kind``, ending at time ``now``."""
        self._decay(now)
        self.recent[kind] += seconds

    def count(self, now: float, *, steps: float = 0.0, iterations: float = 0.0) -> None:
        """``steps`` on which the world model could train, and ``iterations`` it made, up to ``now``."""
        self._decay(now)
        self.recent_steps += steps
        self.recent_iterations += iterations

    def wm_rate(self) -> float | None:
        """The world model's recent iterations per step; None before a step has counted."""
        return self.recent_iterations / self.recent_steps if self.recent_steps > 0 else None

    def may_replay(self) -> bool:
        total = sum(self.recent.values())
        if total > 0 and self.recent[POLICY] > self.policy_share * total:
            return False
        rate = self.wm_rate()
        return rate is None or rate >= self.wm_floor
