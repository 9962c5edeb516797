"""How the learner splits its time between the policy and the world model: one rule for
`studio serve` (measured seconds) and `studio simulate` (the cost table ``LearnerCosts`` below).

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

import dataclasses
import math
from dataclasses import dataclass

from studio.core.errors import StudioError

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


# What the learner's work costs and how much of it `studio serve` gets, in milliseconds of the learner
# thread's time while serving with the page open: its own compute plus the waits for a core and the
# interpreter that the control loop, viser and the browser cause. `studio simulate` spends exactly this
# budget, deterministically: each step adds ``ms_per_step``, every policy update and recomputed feature
# row is charged at its cost, and what is left buys world-model iterations. The defaults were measured
# with `python benchmarks/realtime.py --json` (the learner's time split, its updates, recomputed features
# and iterations per step while the page is open and a key is held a quarter of the time) on the 2-core
# Intel machine; docs/history/learner-budget.md has the runs and the arithmetic. `studio calibrate --out FILE`
# (studio/runs/calibrate.py) does that arithmetic for the machine it runs on, and `studio simulate --learner-costs FILE`
# spends that budget.


@dataclass(frozen=True)
class LearnerCosts:
    """The learner budget `studio simulate` models (milliseconds of one core), calibrated from
    `benchmarks/realtime.py --json` with the page open and a key held 0.5 s in every 2 s (2026-12-18,
    a 2-core Intel Xeon with AMX, so bfloat16; docs/history/learner-budget.md shows the arithmetic)."""

    ms_per_step: float = 47.6
    """Learner time per control step that studio serve's learner thread gets while a person teaches."""
    wm_iteration_ms: float = 43.9
    """One world-model iteration (10 sequences of 11 steps, each predicting its last 2 frames, the
    encoder learning from the last 2 frames)."""
    wm_all_steps_ms: float = 93.5
    """One world-model iteration of 10 sequences with the loss on every step (--wm-loss all)."""
    policy_update_ms: float = 2.88
    """One policy update on cached features (a correction's own update or a replay mini-batch): 5.65 ms
    with autograd on that machine, times 0.51, what ``PolicyHead.sgd_step`` takes of autograd's time at
    the pendulum's mix of batch sizes (`benchmarks/policy_update.py`, 2026-12-21, 2-core AMD EPYC)."""
    feature_ms: float = 1.45
    """Recomputing one stored sample's state representation from its raw history."""
    step_ms: float = 7.85
    """Handling one step's record (buffers, bookkeeping, waits for the interpreter beside the UI)."""
    # How the costs grow with the sequence length tau and the batch (class constants, not fields, so
    # the configs and sweep hashes of runs at the calibrated design stay as they were). The costs above
    # were measured at ``calibrated_tau``, ``calibrated_batch`` sequences and ``calibrated_targets``.
    calibrated_tau = 10
    calibrated_batch = 10
    calibrated_targets = 2
    wm_per_step_share = 0.31
    """Of a world-model iteration at the calibrated design, the share that grows with the frames
    encoded (batch x sequence steps: the encodings without a gradient and the LSTM); the rest (the
    decoder, the last frames' encoder passes, Adam) grows with the predictions (batch x targets):
    31 ms at tau 10, 57 ms at tau 40, 40.5 ms for 20 sequences of 10 with 1 prediction each (bf16, one
    thread, 2026-12-18)."""
    feature_per_step_share = 0.84
    """Of a recomputed feature row at ``calibrated_tau``, the share that grows in proportion to tau
    (1.9 ms at tau 10, 6.5 ms at 40)."""
    recall_share = 0.3
    """What the recall decoder (--recall-steps) adds to an iteration, as a share of one at the
    calibrated design (about 9.4 ms for 20 predictions, against 31 ms alone)."""

    def _scale(self, share: float, tau: int) -> float:
        return (1.0 - share) + share * tau / self.calibrated_tau

    def wm_ms(
        self, loss_steps: str, tau: int | None = None, recall: bool = False, *, batch: int | None = None, targets: int | None = None
    ) -> float:
        """One world-model iteration of ``batch`` sequences (None: ``calibrated_batch``) of ``tau``
        steps (None: the memoryless autoencoder, whose cost does not depend on tau), each with
        ``targets`` predictions (the last-step loss; None: ``calibrated_targets``), with the recall
        decoder or without."""
        batch, targets = batch or self.calibrated_batch, targets or self.calibrated_targets
        if loss_steps != "last":
            return self.wm_all_steps_ms * batch / self.calibrated_batch * self._scale(self.wm_per_step_share, tau or self.calibrated_tau)
        predictions = batch * targets / (self.calibrated_batch * self.calibrated_targets)
        if tau is None:
            return self.wm_iteration_ms * predictions
        encoded = batch * (tau + targets - 1) / (self.calibrated_batch * (self.calibrated_tau + self.calibrated_targets - 1))
        share = self.wm_per_step_share
        return (
            self.wm_iteration_ms * ((1.0 - share) * predictions + share * encoded)
            + recall * self.recall_share * self.wm_iteration_ms * predictions
        )

    def row_ms(self, tau: int | None = None) -> float:
        """Recomputing one stored sample's state representation from a history of ``tau`` steps."""
        return self.feature_ms * self._scale(self.feature_per_step_share, tau or self.calibrated_tau)

    def __post_init__(self) -> None:
        for name in COST_FIELDS:
            value = getattr(self, name)
            _require(
                isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0,
                f"learner cost {name} must be a number > 0, got {value!r}",
            )

    def policy_ms(self, updates: float, rows: float, steps: float = 1.0, tau: int | None = None) -> float:
        """The policy's learner time for ``steps`` step records, ``updates`` policy updates and ``rows``
        recomputed feature rows."""
        return steps * self.step_ms + updates * self.policy_update_ms + rows * self.row_ms(tau)

    # How `measured` splits the policy's time where a run did not time its updates and feature rows
    # (session 13's arithmetic, which made the table above): step records, updates, rows in these proportions.
    proportions = (7.85, 5.65, 1.45)

    @classmethod
    def measured(
        cls,
        *,
        period_ms: float,
        shares: dict,
        wm_per_step: float,
        updates_per_step: float,
        rows_per_step: float,
        update_ms: float | None = None,
        row_ms: float | None = None,
    ) -> LearnerCosts:
        """The table a served session measures (docs/history/learner-budget.md has the arithmetic), at the calibrated
        design (``calibrated_batch`` sequences of ``calibrated_tau``, ``calibrated_targets`` predictions each).

        ``shares``: the learner's wall time by part (``world_model``, ``policy``, ``publish``, ``idle``,
        summing to about 1). The learner gets the step's time less publishing and idling; an iteration
        costs the world model's share of a step over the iterations per step; the all-step iteration
        keeps the defaults' ratio to it. ``update_ms`` and ``row_ms``: an update's and a recomputed
        row's measured wall time (the learner's own timers); the rest of the policy's time per step is
        the step records'. Without them the policy's time is split between step records, updates and
        rows in ``proportions``."""
        _require(wm_per_step > 0, f"no world-model iterations were measured ({wm_per_step}): the costs cannot be worked out")
        _require(shares.get("policy", 0) > 0, "no policy time was measured: the costs cannot be worked out")
        default = cls()
        wm_ms = shares["world_model"] * period_ms / wm_per_step
        policy_ms = shares["policy"] * period_ms
        if update_ms is None or row_ms is None:
            step_share, update_share, row_share = cls.proportions
            scale = policy_ms / (step_share + updates_per_step * update_share + rows_per_step * row_share)
            step_ms, update_ms, row_ms = scale * step_share, scale * update_share, scale * row_share
        else:
            step_ms = policy_ms - updates_per_step * update_ms - rows_per_step * row_ms
            _require(step_ms > 0, f"the updates and rows took more than the policy's measured time ({policy_ms:.2f} ms a step)")
        return cls(
            ms_per_step=period_ms * (1.0 - shares.get("publish", 0.0) - shares.get("idle", 0.0)),
            wm_iteration_ms=wm_ms,
            wm_all_steps_ms=wm_ms * default.wm_all_steps_ms / default.wm_iteration_ms,
            policy_update_ms=update_ms,
            feature_ms=row_ms,
            step_ms=step_ms,
        )

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


COST_FIELDS = tuple(f.name for f in dataclasses.fields(LearnerCosts))  # the six costs, in milliseconds


def learner_costs_from(values) -> LearnerCosts:
    """A LearnerCosts from a mapping of its fields (a `--learner-costs` file; other keys, such as where it was
    measured, are kept out), with a clear error for anything else."""
    if not isinstance(values, dict):
        raise StudioError(f"learner costs must be a JSON object of {', '.join(COST_FIELDS)}, got {type(values).__name__}")
    missing = [name for name in COST_FIELDS if name not in values]
    if missing:
        raise StudioError(f"learner costs lack {', '.join(missing)} (a file written by `studio calibrate` has them all)")
    return LearnerCosts(**{name: values[name] for name in COST_FIELDS})


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise StudioError(message)
