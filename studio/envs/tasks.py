"""The paper's task variants under short names, and `make_env` for any gymnasium id.

| name        | env                                          | episode | frame                    |
|-------------|----------------------------------------------|---------|--------------------------|
| pendulum    | Pendulum-v1, starts hanging (docs/method.md)  | 400     | 500x500                  |
| mountaincar | MountainCarContinuous-v0, car drawn 2x size  | 400     | 400x600, cols 80:-80     |
| carracing   | CarRacing-v3, no zoom-in at the start        | 1000    | 96x96, rows 48: gray 127 |
| conveyor    | the orange selector, simulated (conveyor.py) | 600     | 420x240, rows :240       |
| lunarlander | LunarLanderContinuous-v3, dims (side, main)  | 400     | 400x600, rows :320, a 320-col window on the lander |
| lunarlander-pad, lunarlander-full | the same, other frames (lunarlander.py) | 400 | rows :320 cols 100:500; all of it |
| pusht       | Push-T, studio's own on pymunk (pusht.py)    | 300     | 512x512, rows and cols 48:464 |
| pusht-full  | the same, the whole table                    | 300     | 512x512                  |

Anything else is passed to ``gymnasium.make`` (``module:EnvName-v0`` included).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.continuous_mountain_car import Continuous_MountainCarEnv
from gymnasium.envs.classic_control.pendulum import PendulumEnv

from studio.core.config import FRAME_MARK, task_of
from studio.core.errors import StudioError
from studio.envs import lunarlander, pusht
from studio.envs.carracing import FixedZoomCarRacing, car_state, occlude_bottom_half
from studio.envs.conveyor import Conveyor, crop_camera_window
from studio.envs.plugins import import_user_module
from studio.envs.wrappers import ImageObservation

EPISODE_STEPS = {
    "pendulum": 400,
    "mountaincar": 400,
    "carracing": 1000,
    "conveyor": 600,
    **dict.fromkeys(lunarlander.TASKS, lunarlander.EPISODE_STEPS),
    **dict.fromkeys(pusht.TASKS, pusht.EPISODE_STEPS),
}
TASKS = tuple(EPISODE_STEPS)


class SwingUpPendulum(PendulumEnv):
    """Pendulum-v1 that starts hanging down: theta = pi + N(0, 0.1), theta_dot ~ U(-1, 1).

    Drawn with cv2 as gymnasium draws it (500x500, red rod, black axle, an arc for the last
    torque) but without gymnasium's per-frame image loading, about 10x faster, and mirrored left
    to right, so that a positive torque (the right arrow key) pushes the upright rod to the right.
    """

    rod_color = (204, 77, 77)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        theta = math.pi + self.np_random.normal(0.0, 0.1)
        self.state = np.array([theta, self.np_random.uniform(-1.0, 1.0)])
        return self._get_obs(), {}

    def render(self):
        if self.render_mode != "rgb_array":
            return super().render()
        size = self.screen_dim
        scale = size / 4.4
        center = np.array([size / 2, size / 2])
        frame = np.full((size, size, 3), 255, dtype=np.uint8)
        theta = float(self.state[0])
        tip = center + scale * np.array([math.sin(theta), -math.cos(theta)])
        half_width = int(0.1 * scale)
        p0, p1 = tuple(np.round(center).astype(int)), tuple(np.round(tip).astype(int))
        cv2.line(frame, p0, p1, self.rod_color, 2 * half_width, cv2.LINE_AA)
        cv2.circle(frame, p0, half_width, self.rod_color, -1, cv2.LINE_AA)
        cv2.circle(frame, p1, half_width, self.rod_color, -1, cv2.LINE_AA)
        if self.last_u is not None and abs(float(self.last_u)) > 1e-3:
            u = float(self.last_u)
            radius = int(scale * 0.45)
            sweep = 150.0 * min(abs(u) / self.max_torque, 1.0)
            # positive torque turns clockwise on screen (the picture is mirrored: see the class doc);
            # cv2 angles run clockwise
            start, end = (-90.0, -90.0 + sweep) if u > 0 else (-90.0, -90.0 - sweep)
            cv2.ellipse(frame, p0, (radius, radius), 0.0, start, end, (40, 40, 40), 6, cv2.LINE_AA)
            tip_angle = math.radians(end)
            arrow_tip = center + radius * np.array([math.cos(tip_angle), math.sin(tip_angle)])
            cv2.circle(frame, tuple(np.round(arrow_tip).astype(int)), 9, (40, 40, 40), -1, cv2.LINE_AA)
        cv2.circle(frame, p0, int(0.05 * scale), (0, 0, 0), -1, cv2.LINE_AA)
        return frame


class BigCarMountainCar(Continuous_MountainCarEnv):
    """MountainCarContinuous-v0 drawn with cv2, the car twice the stock size (80x40 px), so that it
    stays visible after cropping to columns 80:-80 and resizing to 64x64."""

    width, height = 600, 400
    car_width, car_height, clearance = 80, 40, 20

    def __init__(self, render_mode: str | None = None, goal_velocity: float = 0.0):
        super().__init__(render_mode=render_mode, goal_velocity=goal_velocity)
        self._scale = self.width / (self.max_position - self.min_position)
        xs = np.linspace(self.min_position, self.max_position, 200)
        track = np.stack([(xs - self.min_position) * self._scale, self._y(xs)], axis=1)
        ground = np.concatenate([track, [[self.width, self.height], [0, self.height]]])
        self._background = np.full((self.height, self.width, 3), 255, dtype=np.uint8)
        cv2.fillPoly(self._background, [ground.astype(np.int32)], (200, 200, 200))
        cv2.polylines(self._background, [track.astype(np.int32)], False, (0, 0, 0), 3)
        flag_x = int((self.goal_position - self.min_position) * self._scale)
        flag_y = int(self._y(self.goal_position))
        cv2.line(self._background, (flag_x, flag_y), (flag_x, flag_y - 60), (0, 0, 0), 3)
        flag = np.array([[flag_x, flag_y - 60], [flag_x, flag_y - 40], [flag_x + 30, flag_y - 50]])
        cv2.fillPoly(self._background, [flag.astype(np.int32)], (0, 160, 230))

    def _y(self, x):
        """Screen row of the track at position x (row 0 is the top)."""
        return self.height - self._height(x) * self._scale

    def render(self):
        if self.render_mode != "rgb_array":
            return super().render()
        frame = self._background.copy()
        pos = float(self.state[0])
        angle = math.cos(3 * pos)
        rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
        base = np.array([(pos - self.min_position) * self._scale, self._height(pos) * self._scale])
        w, h, c = self.car_width, self.car_height, self.clearance

        def to_screen(points):
            world = np.asarray(points, dtype=np.float64) @ rotation.T + base
            return np.stack([world[:, 0], self.height - world[:, 1]], axis=1)

        body = to_screen([[-w / 2, c], [-w / 2, c + h], [w / 2, c + h], [w / 2, c]])
        cv2.fillPoly(frame, [np.round(body).astype(np.int32)], (40, 40, 40))
        for wheel in to_screen([[w / 4, c], [-w / 4, c]]):
            cv2.circle(frame, tuple(np.round(wheel).astype(int)), int(h / 2.5), (90, 90, 90), -1)
        return frame


def _crop_mountaincar(frame: np.ndarray) -> np.ndarray:
    return frame[:, 80:-80]


def physics_state(env) -> np.ndarray:
    """The classic-control physics state, exact (float64): pendulum (theta, theta_dot) with theta
    0 upright and unwrapped, mountain car (position, velocity). The oracles read the same, so a
    remote teacher given this vector answers exactly as a local one (``studio.teachers.mirror``)."""
    return np.array(env.unwrapped.state, dtype=np.float64)


gym.register("studio/SwingUpPendulum-v0", entry_point=SwingUpPendulum, max_episode_steps=EPISODE_STEPS["pendulum"])
gym.register("studio/BigCarMountainCar-v0", entry_point=BigCarMountainCar, max_episode_steps=EPISODE_STEPS["mountaincar"])
gym.register("studio/FixedZoomCarRacing-v0", entry_point=FixedZoomCarRacing, max_episode_steps=EPISODE_STEPS["carracing"])
gym.register("studio/Conveyor-v0", entry_point=Conveyor, max_episode_steps=EPISODE_STEPS["conveyor"])
gym.register("studio/LunarLander-v0", entry_point=lunarlander.SideFirstLunarLander, max_episode_steps=lunarlander.EPISODE_STEPS)
gym.register("studio/PushT-v0", entry_point=pusht.PushT, max_episode_steps=pusht.EPISODE_STEPS)

# task name -> (registered id, ImageObservation keywords)
_VARIANTS = {
    "pendulum": ("studio/SwingUpPendulum-v0", {"true_state": physics_state}),
    "mountaincar": ("studio/BigCarMountainCar-v0", {"frame_transform": _crop_mountaincar, "true_state": physics_state}),
    "carracing": ("studio/FixedZoomCarRacing-v0", {"frame_source": "obs", "frame_transform": occlude_bottom_half, "true_state": car_state}),
    # the observation is the state vector: info["state"] by default, and Conveyor.set_state for the mirror
    "conveyor": ("studio/Conveyor-v0", {"frame_transform": crop_camera_window}),
    # the observation is the state vector (info["state"]); SideFirstLunarLander.set_state for the mirror
    **{task: ("studio/LunarLander-v0", {"frame_transform": lunarlander.frame_transform(task)}) for task in lunarlander.TASKS},
    # the observation is the state vector (info["state"]); PushT.set_state for the mirror
    **{task: ("studio/PushT-v0", {"frame_transform": pusht.frame_transform(task)}) for task in pusht.TASKS},
}


@dataclass(frozen=True)
class Crop:
    """A window of the picture, as fractions of its width and height (``left, top, right, bottom``),
    cut after the task's own frame transform (``before``) and before the resize to 64x64."""

    box: tuple[float, float, float, float]
    before: Callable[[np.ndarray], np.ndarray] | None = None

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        if self.before is not None:
            frame = self.before(frame)
        height, width = frame.shape[:2]
        left, top, right, bottom = self.box
        x0, y0 = min(int(left * width), width - 1), min(int(top * height), height - 1)
        x1, y1 = max(x0 + 1, round(right * width)), max(y0 + 1, round(bottom * height))
        return frame[y0:y1, x0:x1]


def frame_option(name: str) -> tuple[str, tuple[float, float, float, float] | None]:
    """``ENV@crop=LEFT,TOP,RIGHT,BOTTOM`` -> (ENV, the window); a name without ``@`` -> (name, None).

    The window is in fractions of the picture the env draws (0 the left or top edge, 1 the right or
    bottom), so ``pendulum@crop=0.25,0,0.75,0.5`` is the middle half of the pendulum's top half.

    Raises:
        StudioError: anything else after the ``@``, or a window that is not inside the picture.
    """
    task = task_of(name)
    if task == name:
        return name, None
    option = name[len(task) + len(FRAME_MARK) :]
    usage = f"{task}{FRAME_MARK}crop=LEFT,TOP,RIGHT,BOTTOM (fractions of the picture, e.g. {task}{FRAME_MARK}crop=0.25,0.25,0.75,0.75)"
    key, _, value = option.partition("=")
    if key != "crop" or not value:
        raise StudioError(f"unknown frame option {option!r} in env {name!r}: write {usage}")
    try:
        box = tuple(float(part) for part in value.split(","))
    except ValueError:
        raise StudioError(f"bad crop in env {name!r}: four numbers are needed, {usage}") from None
    if len(box) != 4 or not all(math.isfinite(v) for v in box):
        raise StudioError(f"bad crop in env {name!r}: four numbers are needed, {usage}")
    left, top, right, bottom = box
    if not (0 <= left < right <= 1 and 0 <= top < bottom <= 1):
        raise StudioError(
            f"bad crop in env {name!r}: the window must lie inside the picture with 0 <= LEFT < RIGHT <= 1 and "
            f"0 <= TOP < BOTTOM <= 1, got {value}"
        )
    return task, box


def make_env(name: str, *, episode_steps: int | None = None, options: dict | None = None) -> ImageObservation:
    """Build the image-observation env for a task name or any gymnasium id, with an optional frame
    option (``ENV@crop=...``, ``frame_option``). ``options``: keywords for the env's constructor
    (``gym.make``), e.g. a stage's ``env_options``.

    Raises:
        StudioError: unknown id, no ``rgb_array`` rendering, a non-Box action space, or a bad frame option.
    """
    name, crop = frame_option(name)
    if crop is not None:
        made = make_env(name, episode_steps=episode_steps, options=options)
        wrapped = made.env
        kept = {"size": made.size, "frame_source": made.frame_source, "true_state": made.true_state}
        return ImageObservation(wrapped, frame_transform=Crop(crop, made.frame_transform), **kept)
    if name in _VARIANTS:
        env_id, wrapper_options = _VARIANTS[name]
        env = gym.make(env_id, render_mode="rgb_array", max_episode_steps=episode_steps or EPISODE_STEPS[name], **(options or {}))
        return ImageObservation(env, **wrapper_options)
    if ":" in name:  # module:EnvName-v0 -- importing the module registers the env
        module, _, env_id = name.partition(":")
        try:
            import_user_module(module)
        except Exception as exc:  # user code: any error in it is bad input, not a crash
            raise StudioError(f"unknown env {name!r}: cannot import module {module!r} ({exc})") from None
        name = env_id
    try:
        spec = gym.spec(name)
    except (gym.error.Error, ModuleNotFoundError, ImportError) as exc:
        raise StudioError(
            f"unknown env {name!r}: use one of {', '.join(TASKS)} or a gymnasium id (e.g. Pendulum-v1, or module:EnvName-v0) ({exc})"
        ) from None
    modes = _render_modes(spec)
    if modes is not None and "rgb_array" not in modes:
        raise StudioError(f"env {name!r} does not render 'rgb_array' frames (it offers {modes}); studio learns from pixels")
    if not episode_steps and spec.max_episode_steps is None:
        raise StudioError(f"env {name!r} has no time limit: pass --episode-steps N so that episodes end")
    kwargs = {"max_episode_steps": episode_steps} if episode_steps else {}
    kwargs.update(options or {})
    try:
        env = gym.make(name, render_mode="rgb_array", **kwargs)
    except Exception as exc:  # user code: any error in it is bad input, not a crash
        raise StudioError(f"could not make env {name!r} with render_mode='rgb_array': {type(exc).__name__}: {exc}") from None
    try:
        return ImageObservation(env)
    except StudioError:
        env.close()
        raise


def _render_modes(spec) -> list | None:
    """The render modes an env class declares, or None where it cannot be told without making it."""
    entry = spec.entry_point
    if callable(entry):
        cls = entry
    else:
        try:
            from gymnasium.envs.registration import load_env_creator

            cls = load_env_creator(entry)
        except Exception:
            return None
    metadata = getattr(cls, "metadata", None)
    if not isinstance(metadata, dict):
        return None
    return list(metadata.get("render_modes", []))
