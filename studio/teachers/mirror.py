"""A remote teacher's view of the server's env, rebuilt from what the teacher API sends.

`studio teach` runs the very ``SimulatedTeacher`` and oracles that `studio simulate` runs. Those
read the true state from an env; over the API the teacher gets the state as a vector each step
(``info["state"]``) and, once per episode, what does not change within it (``teacher_context``:
CarRacing's track). ``MirrorEnv`` holds a local, never-stepped env of the same id and writes
the received state into it, so an oracle reads exactly the numbers it would read on the server.

    pendulum, mountaincar   env.unwrapped.state = state (the exact float64 physics state)
    carracing               a stand-in with the episode's track and the car's pose and velocity
    any other gymnasium id  env.unwrapped.state = state where the env has a ``state`` attribute
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from studio.envs import ImageObservation, make_env
from studio.errors import StudioError


def teacher_context(env: ImageObservation) -> dict | None:
    """What a remote teacher needs once per episode besides the per-step state (JSON-ready)."""
    racing = env.env.unwrapped
    if hasattr(racing, "track") and hasattr(racing, "car"):
        return {"track": [[float(v) for v in point] for point in racing.track]}
    return None


class MirrorEnv:
    """The server's env as an oracle sees it, set from the API's state vectors.

    Args:
        env: the env id the server runs (its ``hello`` message names it).
        episode_steps: as the server's (only the action bounds matter here).
    """

    def __init__(self, env: str, episode_steps: int | None = None) -> None:
        self.name = env
        self.local = make_env(env, episode_steps=episode_steps)
        self.local.reset(seed=0)
        self._racing = hasattr(self.local.env.unwrapped, "track") and hasattr(self.local.env.unwrapped, "car")
        self._track: list | None = None
        self._view = None

    @property
    def action_dim(self) -> int:
        return self.local.action_dim

    @property
    def env(self):
        """What the oracle is given: the env with the received state in it."""
        if self._view is None:
            raise StudioError("no state received yet: the server sends it only to sessions started with --allow-scripted-teacher")
        return self._view

    def normalize_action(self, env_action: np.ndarray) -> np.ndarray:
        return self.local.normalize_action(env_action)

    def set_context(self, context: dict | None) -> None:
        """A new episode's constants (CarRacing: the track)."""
        if self._racing:
            track = (context or {}).get("track")
            if not isinstance(track, list) or not track:
                raise StudioError("the server sent no track for this CarRacing episode")
            self._track = [tuple(float(v) for v in point) for point in track]

    def set_state(self, state) -> None:
        state = np.asarray(state, dtype=np.float64)
        if self._racing:
            if self._track is None:
                raise StudioError("a CarRacing state arrived before its episode's track")
            x, y, angle, vx, vy = (float(v) for v in state[:5])
            hull = SimpleNamespace(position=(x, y), angle=angle, linearVelocity=(vx, vy), angularVelocity=float(state[5]))
            self._view = SimpleNamespace(unwrapped=SimpleNamespace(track=self._track, car=SimpleNamespace(hull=hull)))
            return
        unwrapped = self.local.env.unwrapped
        if not hasattr(unwrapped, "state"):
            raise StudioError(f"env {self.name!r} keeps no 'state' attribute to mirror; its oracle cannot run remotely")
        unwrapped.state = state.copy()
        self._view = self.local.env

    def close(self) -> None:
        self.local.close()
