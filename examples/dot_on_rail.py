"""A custom env for studio, start to finish: a dot on a rail that must be brought to the middle.

The dot slides on a horizontal rail with a little friction; the action is a force. The agent sees
only the picture, so it must learn from frames where the dot is *and* which way it is moving.

What studio needs from an env (the pieces below are marked):
1. a gymnasium env with a bounded Box action space,
2. ``render_mode="rgb_array"`` frames (any size: studio turns them into 64x64 grayscale),
3. a time limit (``max_episode_steps`` when you register it, or ``--episode-steps``),
4. for the simulated teacher, an oracle: ``oracle(env) -> action`` in the env's own units,
   reading the true state from ``env.unwrapped``,
5. for ``studio teach`` (a scripted teacher over the network), an env whose observation *is* its
   ``state`` attribute, or one with a ``set_state(vector)`` method, so the teacher's copy of the env
   can be set to what the server sends.

Run it from this folder (studio finds the module in the working directory):

    studio simulate --env dot_on_rail:DotOnRail-v0 --oracle dot_on_rail:oracle --steps 2000 --seeds 2 --out /tmp/dot
    studio serve --env dot_on_rail:DotOnRail-v0
"""

from __future__ import annotations

import cv2
import gymnasium as gym
import numpy as np


class DotOnRail(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}  # (2) pixels for the agent

    def __init__(self, render_mode: str | None = None) -> None:
        self.render_mode = render_mode
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)  # (1) a force
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float64)
        self.state = np.zeros(2)  # (5) position in [-1, 1], velocity: the observation is the state

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = np.array([self.np_random.choice([-0.8, 0.8]) + self.np_random.normal(0, 0.05), 0.0])
        return self.state.copy(), {}

    def step(self, action):
        force = float(np.clip(np.asarray(action).ravel()[0], -1.0, 1.0))
        position, velocity = self.state
        velocity = 0.95 * velocity + 0.01 * force
        position = float(np.clip(position + velocity, -1.0, 1.0))
        if abs(position) == 1.0:
            velocity = 0.0  # the rail's ends stop the dot
        self.state = np.array([position, velocity])
        reward = -abs(position) - 0.1 * force * force
        return self.state.copy(), reward, False, False, {}

    def set_state(self, vector) -> None:  # (5) explicit, though the observation already is the state
        self.state = np.asarray(vector, dtype=np.float64)[:2].copy()

    def render(self):
        frame = np.full((128, 256, 3), 255, np.uint8)
        cv2.line(frame, (16, 64), (240, 64), (120, 120, 120), 3)
        cv2.line(frame, (128, 48), (128, 80), (0, 160, 0), 3)  # the target in the middle
        x = int(round(128 + 112 * float(self.state[0])))
        cv2.circle(frame, (x, 64), 14, (30, 30, 200), -1, cv2.LINE_AA)
        return frame


def oracle(env) -> np.ndarray:
    """(4) A PD controller on the true state: the teacher's action in the env's units."""
    position, velocity = env.unwrapped.state
    return np.array([np.clip(-2.0 * position - 40.0 * velocity, -1.0, 1.0)], np.float32)


gym.register("DotOnRail-v0", entry_point=DotOnRail, max_episode_steps=200)  # (3) episodes end
