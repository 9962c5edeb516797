"""Occluded Car Racing (docs/method.md): CarRacing-v3 seen through its 96x96 state frame with the
bottom half grayed out, so the car itself and the indicator bar are hidden from the learner.

    CarRacing.step draws the 96x96 frame (its observation) --> wrapper.last_frame (UI, unoccluded)
                                                          \\-> occlude_bottom_half -> 64x64 gray

The frame is the env's own observation (``frame_source="obs"``): CarRacing draws it in every
step anyway, and a second ``render()`` would double the cost of a step. The true state, which
the image hides, is ``car_state`` in ``info["state"]``.
"""

from __future__ import annotations

import warnings

import numpy as np

with warnings.catch_warnings():  # Box2D's SWIG bindings warn about their own types on import
    warnings.simplefilter("ignore", DeprecationWarning)
    from gymnasium.envs.box2d.car_dynamics import SIZE, WHEELPOS
    from gymnasium.envs.box2d.car_racing import CarRacing

WHEELBASE = (WHEELPOS[0][1] - WHEELPOS[2][1]) * SIZE  # front to rear axle, 3.24 world units
OCCLUDED_FROM_ROW = 48  # of 96: the car sits at about rows 67-76, the indicator bar at 84-95
OCCLUSION_GRAY = 127
CAR_STATE_FIELDS = ("x", "y", "angle", "vx", "vy", "angular_velocity", "steering_angle", "tiles_visited")


class FixedZoomCarRacing(CarRacing):
    """CarRacing-v3 whose camera is at its driving zoom from the first frame.

    Stock CarRacing zooms in from far above during the first second of an episode (50 steps;
    the zoom depends on ``self.t`` only, not on the physics). Those frames would look unlike
    all later ones, so ``reset`` skips the animation and redraws the first frame at full zoom.
    The car, the track, the rewards and the 1000-step episodes are the stock ones.
    """

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)
        self.t = 1.0  # the zoom animation's end
        self.state = self._render("state_pixels")
        return self.state, {}


def occlude_bottom_half(frame: np.ndarray) -> np.ndarray:
    """A copy of the (96, 96, 3) frame with rows 48 and below set to gray 127."""
    occluded = frame.copy()
    occluded[OCCLUDED_FROM_ROW:] = OCCLUSION_GRAY
    return occluded


def car_state(env) -> np.ndarray:
    """The true state the image hides, (8,) as named by ``CAR_STATE_FIELDS``.

    Position and velocity are in world units (the track is 13.3 wide), the angle in radians
    (0 faces +y), the steering angle of the front wheels in radians (positive turns left), and
    the share of track tiles visited so far.
    """
    racing = env.unwrapped
    hull = racing.car.hull
    return np.array(
        [
            hull.position[0],
            hull.position[1],
            hull.angle,
            hull.linearVelocity[0],
            hull.linearVelocity[1],
            hull.angularVelocity,
            racing.car.wheels[0].joint.angle,
            racing.tile_visited_count / max(len(racing.track), 1),
        ],
        dtype=np.float64,
    )
