"""Oracle controllers on the true state, the simulated teacher's knowledge.

An oracle is ``function(env) -> action`` in the env's own action units, reading the true state
from ``env.unwrapped``. A custom env brings its own with ``--oracle module:function``.
"""

from __future__ import annotations

import importlib
import math
from typing import Callable

import numpy as np

from studio.errors import StudioError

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


ORACLES: dict[str, Oracle] = {"pendulum": pendulum_oracle, "mountaincar": mountaincar_oracle}


def load_oracle(name: str | None, env_name: str) -> Oracle:
    """The oracle for ``env_name``, or the one named by ``name`` (a task name or module:function)."""
    key = name or env_name
    if key in ORACLES:
        return ORACLES[key]
    if name is None or ":" not in key:
        raise StudioError(
            f"no oracle for env {env_name!r}: pass --oracle module:function (a function(env) that "
            f"returns the teacher's action in the env's units) or one of {', '.join(ORACLES)}"
        )
    module_name, _, attr = key.partition(":")
    try:
        module = importlib.import_module(module_name)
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
            f"oracle {name!r} returned {action.tolist()!r}; it must return {expected} finite number(s) "
            "in the env's own action units"
        )
