"""Oracle controllers on the true state, the simulated teacher's knowledge.

An oracle is ``function(env) -> action`` in the env's own action units, reading the true state
from ``env.unwrapped``. A custom env brings its own with ``--oracle module:function``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from studio.core.config import task_of
from studio.core.errors import StudioError
from studio.envs import conveyor, lunarlander, pusht
from studio.envs.carracing import WHEELBASE
from studio.envs.plugins import import_user_module

Oracle = Callable[[object], np.ndarray]


def pendulum_oracle(env) -> np.ndarray:
    """Energy-pumping swing-up, then a linear balancing controller near the top.

    With theta = 0 upright, the dynamics give theta'' = 1.5 g/l sin(theta) + 3 u / (m l^2), so
    E = 0.5 theta'^2 + 1.5 g (cos(theta) - 1) is 0 at rest upright and dE/dt = 3 u theta'.
    """
    pendulum = env.unwrapped
    theta, theta_dot = float(pendulum.state[0]), float(pendulum.state[1])
    angle = (theta + math.pi) % (2 * math.pi) - math.pi
    max_torque = float(pendulum.max_torque)
    energy = 0.5 * theta_dot**2 + 1.5 * pendulum.g / pendulum.l * (math.cos(angle) - 1.0)
    if abs(angle) < 0.8 and abs(energy) < 6.0:
        torque = -(10.0 * angle + 2.0 * theta_dot)
    else:
        torque = -2.0 * energy * (1.0 if theta_dot >= 0 else -1.0)  # dE/dt = 3 u theta'
    return np.array([np.clip(torque, -max_torque, max_torque)], dtype=np.float32)


def mountaincar_oracle(env) -> np.ndarray:
    """Pump energy: push in the direction of the velocity (right from rest)."""
    velocity = float(env.unwrapped.state[1])
    return np.array([1.0 if velocity >= 0 else -1.0], dtype=np.float32)


class TrackPlan(NamedTuple):
    """A CarRacing track prepared for driving, one row per track point (N of them)."""

    centre: np.ndarray  # (N, 2) centre-line points
    lengths: np.ndarray  # (N,) distance from each point to the next
    speeds: np.ndarray  # (N,) the speed to drive at each point


LATERAL_ACCEL = 150.0  # world units / s^2 the car may turn with; found by trying 60..300 on 100 tracks
BRAKE_DECEL = 120.0  # world units / s^2 planned when slowing for a turn; brake 0.6 gives about that
# CarRacing aims the front wheels at -steer radians, up to the 0.4 rad lock, with a slow motor;
# 2.5x the pure-pursuit angle turns in sooner (1.0 runs wide on some tracks, 4.0 spins the car)
STEER_GAIN = 2.5
SLIP_SPEED = 4.0  # sideways speed (world units / s) above which the gas is cut: no power oversteer
_plans: dict[int, tuple[list, TrackPlan]] = {}


def plan_track(track: list) -> TrackPlan:
    """Speeds along the centre line: sqrt(LATERAL_ACCEL / curvature), lowered so that every turn
    can be reached by braking at BRAKE_DECEL (a backward pass, twice round the closed loop)."""
    centre = np.array([(x, y) for _, _, x, y in track], dtype=np.float64)
    step = np.roll(centre, -1, axis=0) - centre
    lengths = np.hypot(step[:, 0], step[:, 1])
    direction = np.arctan2(step[:, 1], step[:, 0])
    turn = np.abs((np.roll(direction, -1) - direction + math.pi) % (2 * math.pi) - math.pi)
    curvature = sum(np.roll(turn / lengths, shift) for shift in range(-2, 3)) / 5  # over 5 points
    speeds = np.sqrt(LATERAL_ACCEL / np.maximum(curvature, 1e-6))
    count = len(centre)
    for i in [*range(count - 1, -1, -1)] * 2:
        following = speeds[(i + 1) % count]
        speeds[i] = min(speeds[i], math.sqrt(following**2 + 2 * BRAKE_DECEL * lengths[i]))
    return TrackPlan(centre, lengths, speeds)


def _track_plan(track: list) -> TrackPlan:
    """``plan_track`` once per track object (the env makes a new list at every reset)."""
    cached = _plans.get(id(track))
    if cached is None or cached[0] is not track:  # an id can be reused once a track is gone
        if len(_plans) >= 8:
            _plans.pop(next(iter(_plans)))
        cached = _plans[id(track)] = (track, plan_track(track))
    return cached[1]


def carracing_oracle(env) -> np.ndarray:
    """Pure pursuit of the track's centre line, at the planned speed, with traction control.

    Steers at the centre-line point 6 + 0.2 v ahead of the nearest one; gas or brakes in
    proportion to the gap to the planned speed two points ahead; no gas while the car slides
    sideways. Deterministic given the env's state; about 0.05 ms a call.
    Returns (steer, gas, brake) in CarRacing's units.
    """
    racing = env.unwrapped
    plan = _track_plan(racing.track)
    hull = racing.car.hull
    position = np.array(hull.position, dtype=np.float64)
    angle = float(hull.angle)
    facing = np.array([-math.sin(angle), math.cos(angle)])  # the car drives along its local +y
    velocity = np.array(hull.linearVelocity, dtype=np.float64)
    speed = float(velocity @ facing)
    sideways = float(velocity[0] * facing[1] - velocity[1] * facing[0])
    count = len(plan.centre)
    nearest = int(np.argmin(((plan.centre - position) ** 2).sum(axis=1)))
    ahead, travelled = nearest, 0.0
    while travelled < 6.0 + 0.2 * abs(speed):
        travelled += plan.lengths[ahead]
        ahead = (ahead + 1) % count
    target = plan.centre[ahead] - position
    bearing = (math.atan2(target[1], target[0]) - angle - math.pi / 2 + math.pi) % (2 * math.pi) - math.pi
    wheel_angle = math.atan(2 * WHEELBASE * math.sin(bearing) / math.hypot(target[0], target[1]))
    speed_gap = plan.speeds[(nearest + 2) % count] - speed
    gas = 0.0 if abs(sideways) > SLIP_SPEED else min(max(0.2 * speed_gap, 0.0), 1.0)
    brake = min(max(-0.1 * speed_gap, 0.0), 0.8)  # below 0.9, which locks the wheels
    steer = min(max(-STEER_GAIN * wheel_angle, -1.0), 1.0)  # CarRacing turns left for steer < 0
    return np.array([steer, gas, brake], dtype=np.float32)


def conveyor_oracle(env) -> np.ndarray:
    """The orange selector's teacher: over the next orange, and lifted while the next object is a
    pear (on the belt otherwise). "Next" counts an object until it has passed the end effector's
    disc, so the teacher stays over an orange (or lifted over a pear) for the 6-7 steps it takes to
    clear the end effector after it is judged, rather than leaving at the very step it crosses.

    Objects cross at least 33 steps apart, the end effector crosses the whole belt in 12 and lifts
    or lowers in 8, so it is in place for every object. Lifting for the whole approach, rather than
    just before the pear crosses, asks the policy what comes next, not exactly when; staying until
    the object has passed forgives a policy that moves on a few steps before the teacher does (after
    30 steps out of sight, a learned policy's timing is a few steps off). Returns (x, z) targets in
    the env's units [-1, 1].
    """
    belt = env.unwrapped
    pending = belt.unpassed()
    orange_x = next((x for kind, x, _ in pending if kind == conveyor.ORANGE), belt.ee_x)
    pear_next = bool(pending) and pending[0][0] == conveyor.PEAR
    return np.array([conveyor.action_from_x(orange_x), 1.0 if pear_next else -1.0], dtype=np.float32)


def lunarlander_oracle(env) -> np.ndarray:
    """gymnasium's own heuristic (``gymnasium.envs.box2d.lunar_lander.heuristic``) on the true state:
    lean toward the pad and hover lower the nearer it is, a PD controller on the angle and the height.
    About +280 in about 200 steps (it lands and the episode ends). Returns (side, main) in the env's
    units (SideFirstLunarLander's order).
    """
    lander = env.unwrapped
    main, side = lunarlander.heuristic(lander, lander.state)
    return np.array([side, main], dtype=np.float32)


def pusht_oracle(env) -> np.ndarray:
    """Push-T's scripted pusher (``studio.envs.pusht.pusher``) on the true state: it pushes the block
    where a push brings it nearest its target fastest, going round the block to get there, and
    pushes off-centre to turn it. Returns (right, up) in the env's units, [-1, 1]."""
    return pusht.pusher(env.unwrapped.state)


ORACLES: dict[str, Oracle] = {
    "pendulum": pendulum_oracle,
    "mountaincar": mountaincar_oracle,
    "carracing": carracing_oracle,
    "conveyor": conveyor_oracle,
    **dict.fromkeys(lunarlander.TASKS, lunarlander_oracle),
    **dict.fromkeys(pusht.TASKS, pusht_oracle),
}


def load_oracle(name: str | None, env_name: str) -> Oracle:
    """The oracle for ``env_name``, or the one named by ``name`` (a task name or module:function)."""
    key = name or task_of(env_name)
    if key in ORACLES:
        return ORACLES[key]
    if name is None or ":" not in key:
        raise StudioError(
            f"no oracle for env {env_name!r}: pass --oracle module:function (a function(env) that "
            f"returns the teacher's action in the env's units) or one of {', '.join(ORACLES)}"
        )
    module_name, _, attr = key.partition(":")
    try:
        module = import_user_module(module_name)
    except Exception as exc:  # user code: any error in it is bad input, not a crash
        raise StudioError(f"--oracle {key!r}: cannot import module {module_name!r} ({exc})") from None
    function = getattr(module, attr, None)
    if not callable(function):
        raise StudioError(f"--oracle {key!r}: module {module_name!r} has no function {attr!r}")
    return function


def check_oracle(oracle: Oracle, env, name: str) -> None:
    """Call the oracle once on a freshly reset env: it must return one finite value per action dimension."""
    env.reset(seed=0)
    try:
        action = np.asarray(oracle(env.env), dtype=np.float64)
    except Exception as exc:
        raise StudioError(f"oracle {name!r} failed on a freshly reset env: {type(exc).__name__}: {exc}") from None
    expected = int(np.prod(env.env.action_space.shape))
    if action.size != expected or not np.all(np.isfinite(action)):
        raise StudioError(
            f"oracle {name!r} returned {action.tolist()!r}; it must return {expected} finite number(s) in the env's own action units"
        )
