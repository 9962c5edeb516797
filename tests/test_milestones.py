"""The page's "it has learned" sign: the task done, on its own or with help."""

import math

import numpy as np

from studio.runtime.milestones import MilestoneTracker, describe


def _pendulum(tracker, angles, helped_at=(), episode=1, first_step=1):
    reached = []
    for i, angle in enumerate(angles):
        hit = tracker.step(np.array([angle, 0.0]), i in helped_at, episode, first_step + i)
        if hit is not None:
            reached.append(hit)
    return reached


def test_five_seconds_upright_without_a_correction_is_learned():
    tracker = MilestoneTracker("pendulum", hz=20)
    # hanging, then upright (theta unwrapped: 2 pi is upright too) for 99 steps: not yet
    assert _pendulum(tracker, [math.pi] * 50 + [2 * math.pi + 0.1] * 99) == []
    (hit,) = _pendulum(tracker, [2 * math.pi + 0.1] * 30, first_step=150)
    assert hit.alone and hit.step == 150 and tracker.best == hit
    assert "**Learned:**" in describe(tracker.best) and "on its own" in describe(tracker.best)
    assert _pendulum(tracker, [0.0] * 200, first_step=180) == []  # once per episode


def test_help_during_the_balance_counts_as_help_and_a_fall_restarts_the_count():
    tracker = MilestoneTracker("pendulum", hz=20)
    angles = [0.0] * 60 + [1.0] + [0.0] * 100  # a fall at step 61 restarts the 5 s
    (hit,) = _pendulum(tracker, angles, helped_at={70})
    assert not hit.alone and hit.step == 61 + 100 and "with your help" in describe(tracker.best)
    (alone,) = _pendulum(tracker, [0.0] * 100, episode=2, first_step=500)
    assert alone.alone and tracker.best == alone  # on its own replaces with help
    _pendulum(tracker, [0.0] * 100, helped_at={5}, episode=3, first_step=900)
    assert tracker.best == alone and tracker.count == 3  # help never replaces on its own


def test_mountain_car_help_anywhere_in_the_episode_counts():
    tracker = MilestoneTracker("mountaincar", hz=20)
    assert tracker.step(np.array([-0.5, 0.0]), True, 1, 1) is None
    hit = tracker.step(np.array([0.46, 0.01]), False, 1, 2)
    assert hit is not None and not hit.alone and hit.text == "reached the flag"
    assert tracker.step(np.array([-0.5, 0.0]), False, 2, 3) is None
    assert tracker.step(np.array([0.5, 0.0]), False, 2, 4).alone


def test_tasks_without_a_rule_show_nothing():
    tracker = MilestoneTracker("carracing", hz=50)
    assert tracker.step(np.zeros(8), False, 1, 1) is None and describe(tracker.best) == ""
