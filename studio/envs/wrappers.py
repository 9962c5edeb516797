"""The image-observation wrapper: any gymnasium env with `rgb_array` rendering and a Box action
space, seen as 64x64 grayscale frames and driven by actions normalised to [-1, 1].

    agent action a in [-1, 1]^d --scale--> env action in [low, high]
    env.step -> env.render() (the state *after* the step) -> frame_transform -> gray -> 64x64
                (or, with frame_source="obs", the env's own image observation)

The true (unoccluded) state goes into ``info["state"]`` for teachers; the last full-colour frame,
before the frame transform, is ``wrapper.last_frame`` for the UI. This is where the env step ->
browser frame flow begins; ``to_uint8`` turns a frame back into the pixels that buffers, session
folders and the pages store and show.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import cv2
import gymnasium as gym
import numpy as np

from studio.core.errors import StudioError

FrameTransform = Callable[[np.ndarray], np.ndarray]
TrueState = Callable[[gym.Env], np.ndarray]
FRAME_SOURCES = ("render", "obs")


def to_observation(frame: np.ndarray, size: int = 64) -> np.ndarray:
    """RGB uint8 (H, W, 3) -> grayscale float32 (size, size) in [0, 1].

    Grayscale is the mean of the channels and the resize is cv2's INTER_AREA (as the reference).
    Both are linear, so the colour frame is resized first (about 5x faster on 500x500 frames).
    """
    small = cv2.resize(np.ascontiguousarray(frame), (size, size), interpolation=cv2.INTER_AREA)
    return (small.astype(np.float32).mean(axis=2) / 255.0).astype(np.float32)


def to_uint8(frame: np.ndarray) -> np.ndarray:
    """A frame of floats in [0, 1] (an observation, a predicted frame) as uint8 pixels, rounded to the
    nearest of 0..255 (so a frame made by ``to_observation`` and stored comes back as it was)."""
    return np.clip(np.rint(np.asarray(frame) * 255.0), 0, 255).astype(np.uint8)


class ImageObservation(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Pixels in, normalised actions out.

    It records its constructor arguments as gymnasium's own wrappers do, so ``env.spec`` names it and
    ``gym.make(env.spec)`` rebuilds the same env (``gymnasium.utils.env_checker.check_env`` needs that).

    Args:
        env: an env made with ``render_mode="rgb_array"`` whose action space is a bounded Box.
        size: side of the square observation.
        frame_transform: applied to the rendered RGB frame before the resize (crop, occlusion);
            it must not change the frame in place (``last_frame`` keeps it unchanged).
        frame_source: ``"render"`` draws the frame with ``env.render()`` after every step;
            ``"obs"`` takes the env's own observation as the frame, for envs whose observation
            already is an RGB image (CarRacing), which saves drawing every frame twice.
        true_state: ``function(env) -> vector`` for ``info["state"]``; by default the env's
            observation. Needed with ``frame_source="obs"``, where the observation is the image.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        size: int = 64,
        frame_transform: FrameTransform | None = None,
        frame_source: str = "render",
        true_state: TrueState | None = None,
    ):
        if frame_source not in FRAME_SOURCES:
            raise ValueError(f"frame_source must be one of {FRAME_SOURCES}, not {frame_source!r}")
        if frame_source == "obs" and true_state is None:
            raise ValueError("frame_source='obs' makes the observation the image: pass true_state for info['state']")
        gym.utils.RecordConstructorArgs.__init__(
            self, size=size, frame_transform=frame_transform, frame_source=frame_source, true_state=true_state
        )
        gym.Wrapper.__init__(self, env)
        name = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
        space = env.action_space
        if not isinstance(space, gym.spaces.Box):
            raise StudioError(
                f"env {name!r} has a {type(space).__name__} action space; studio needs a continuous "
                "Box action space (D-COACH corrects actions by a magnitude)"
            )
        if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
            raise StudioError(f"env {name!r} has an unbounded action space; studio needs finite bounds")
        if env.render_mode != "rgb_array":
            raise StudioError(f"env {name!r} does not render 'rgb_array' frames; studio learns from pixels")
        self.size = size
        self.frame_transform = frame_transform
        self.frame_source = frame_source
        self.true_state = true_state
        self._low = space.low.astype(np.float64)
        self._high = space.high.astype(np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=space.shape, dtype=np.float32)
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(size, size), dtype=np.float32)
        self.metadata = {**env.metadata, "render_modes": ["rgb_array"]}  # pixels are all it can learn from
        self.last_frame: np.ndarray | None = None

    @property
    def action_dim(self) -> int:
        return int(np.prod(self.action_space.shape))

    def scale_action(self, action: np.ndarray) -> np.ndarray:
        """Normalised [-1, 1] -> the env's own units."""
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(self._low.shape), -1.0, 1.0)
        return (self._low + (a + 1.0) * 0.5 * (self._high - self._low)).astype(self.env.action_space.dtype)

    def normalize_action(self, env_action: np.ndarray) -> np.ndarray:
        """The env's own units -> normalised [-1, 1] (clipped), flat (A,)."""
        a = np.asarray(env_action, dtype=np.float64).reshape(self._low.shape)
        return np.clip(2.0 * (a - self._low) / (self._high - self._low) - 1.0, -1.0, 1.0).astype(np.float32).ravel()

    def _observe(self, state: Any, info: dict) -> tuple[np.ndarray, dict]:
        frame = state if self.frame_source == "obs" else self.env.render()
        if frame is None:
            raise StudioError("env.render() returned None; studio needs render_mode='rgb_array'")
        self.last_frame = frame
        if self.frame_transform is not None:
            frame = self.frame_transform(frame)
        if self.true_state is not None:
            state = self.true_state(self.env)
        info = dict(info)
        info["state"] = np.asarray(state, dtype=np.float64).copy()
        return to_observation(frame, self.size), info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        state, info = self.env.reset(seed=seed, options=options)
        return self._observe(state, info)

    def step(self, action):
        state, reward, terminated, truncated, info = self.env.step(self.scale_action(action))
        obs, info = self._observe(state, info)
        return obs, float(reward), bool(terminated), bool(truncated), info
