"""The lunar lander from pixels: gymnasium's LunarLanderContinuous-v3, a task nobody tuned studio for.

    the agent's action (side engines, main engine) in [-1, 1]
        -> SideFirstLunarLander.step swaps it to gymnasium's (main, side) -> the stock physics
    env.render(): gymnasium's own 600x400 picture (wrapper.last_frame, what the page shows a person)
        -> the task's frame (below) -> 64x64 gray, what the agent sees

The action dims are swapped so that the keys fall where a person expects them: studio gives
dimension 0 ArrowLeft / ArrowRight and dimension 1 ArrowDown / ArrowUp (runtime/keys.py), so the
side engines (tilt left, tilt right) are on the left and right arrows and the main engine (less,
more thrust) on the down and up arrows. The physics, the rewards and the pictures are the stock
ones; only the episodes are shorter (``EPISODE_STEPS``).

The lander is about 50x40 px of the 600x400 picture (legs included), 5x6 px once the whole
picture is squeezed to 64x64, and the bottom quarter of the picture is the moon's white ground.
So each task name picks a frame (the frame option):

| task                | frame                                                       | lander at 64x64 |
|---------------------|-------------------------------------------------------------|-----------------|
| lunarlander         | ``follow``: rows 0:320, a 320 px wide window centred on the lander (clamped to the picture) | 10x8 px |
| lunarlander-pad     | ``pad``: rows 0:320, columns 100:500, fixed around the landing pad; the lander leaves it beyond x = +-0.67 | 8x8 px |
| lunarlander-full    | ``full``: the whole picture                                  | 5x6 px          |

Rows 0:320 keep the sky and the ground down to 20 px below the pad (row 300), so height and falling
speed are seen against fixed rows; in ``follow`` the sideways speed is seen as the ground sliding by.
``follow`` finds the lander in the picture by its fill colour (no state is read: a frame transform
sees only the picture, so the spec rebuilds the env).
"""

from __future__ import annotations

import warnings

import numpy as np
from gymnasium.utils import EzPickle

with warnings.catch_warnings():  # Box2D's SWIG bindings warn about their own types on import
    warnings.simplefilter("ignore", DeprecationWarning)
    from gymnasium.envs.box2d.lunar_lander import LunarLander
    from gymnasium.envs.box2d.lunar_lander import heuristic as heuristic  # the oracle (studio.teachers.oracles)

EPISODE_STEPS = 400
STATE_FIELDS = ("x", "y", "vx", "vy", "angle", "angular_velocity", "left_leg_contact", "right_leg_contact")
PICTURE_WIDTH, PICTURE_HEIGHT = 600, 400  # gymnasium's VIEWPORT_W, VIEWPORT_H
VIEW_ROWS = 320  # the frame's rows 0:320: the sky and the ground to 20 px below the pad (row 300)
WINDOW = 320  # follow: the window's width
PAD_COLUMNS = (100, 500)  # pad: the fixed columns, centred on the pad (x = 0 is column 300)
LANDER_COLOR = (128, 102, 230)  # gymnasium's fill of the lander's body and legs, and of nothing else
FRAMES = {"lunarlander": "follow", "lunarlander-pad": "pad", "lunarlander-full": "full"}  # task -> frame
TASKS = tuple(FRAMES)


class SideFirstLunarLander(LunarLander):
    """LunarLanderContinuous-v3 whose action is (side engines, main engine), each in [-1, 1].

    Side engines: below -0.5 tilt left (the lander leans and drifts left), above +0.5 tilt right,
    off between; main engine: off below 0, half to full thrust from 0 to 1 (gymnasium's units).
    ``state`` is the last observation (the 8 numbers of ``STATE_FIELDS``), which the oracle reads;
    ``set_state`` writes one there for a remote teacher's mirror (the Box2D bodies stay as they are:
    only the oracle reads the vector).
    """

    def __init__(
        self,
        render_mode: str | None = None,
        gravity: float = -10.0,
        enable_wind: bool = False,
        wind_power: float = 15.0,
        turbulence_power: float = 1.5,
    ) -> None:
        super().__init__(
            render_mode=render_mode,
            continuous=True,
            gravity=gravity,
            enable_wind=enable_wind,
            wind_power=wind_power,
            turbulence_power=turbulence_power,
        )
        EzPickle.__init__(self, render_mode, gravity, enable_wind, wind_power, turbulence_power)  # this class's arguments
        self.state = np.zeros(len(STATE_FIELDS), dtype=np.float64)

    def step(self, action):
        side, main = np.asarray(action, dtype=np.float64).reshape(2)
        obs, reward, terminated, truncated, info = super().step(np.array([main, side]))
        self.state = np.asarray(obs, dtype=np.float64).copy()
        return obs, reward, terminated, truncated, info

    def set_state(self, vector) -> None:
        self.state = np.asarray(vector, dtype=np.float64)[: len(STATE_FIELDS)].copy()


def lander_column(picture: np.ndarray) -> float | None:
    """The column of the lander's centre in the picture (the middle of its fill's extent across), or
    None where none of it is in rows 0:VIEW_ROWS. Every other row and column is searched (about 0.1 ms)."""
    coarse = picture[:VIEW_ROWS:2, ::2]
    found = (coarse[..., 0] == LANDER_COLOR[0]) & (coarse[..., 1] == LANDER_COLOR[1]) & (coarse[..., 2] == LANDER_COLOR[2])
    columns = np.flatnonzero(found.any(axis=0))
    if not columns.size:
        return None
    return float(columns[0] + columns[-1])  # (first + last) / 2, times the stride 2


def follow_window(picture: np.ndarray) -> np.ndarray:
    """``follow``: rows 0:VIEW_ROWS, WINDOW columns centred on the lander, slid back inside the picture
    at its edges (the middle of the picture when the lander is out of sight)."""
    column = lander_column(picture)
    width = picture.shape[1]
    centre = width / 2 if column is None else column
    left = int(np.clip(round(centre - WINDOW / 2), 0, width - WINDOW))
    return picture[:VIEW_ROWS, left : left + WINDOW]


def pad_window(picture: np.ndarray) -> np.ndarray:
    """``pad``: rows 0:VIEW_ROWS, columns PAD_COLUMNS, the part of the sky over the landing pad."""
    return picture[:VIEW_ROWS, PAD_COLUMNS[0] : PAD_COLUMNS[1]]


FRAME_TRANSFORMS = {"follow": follow_window, "pad": pad_window, "full": None}


def frame_transform(task: str):
    """The frame transform of a lunar-lander task name (None: the whole picture)."""
    return FRAME_TRANSFORMS[FRAMES[task]]
