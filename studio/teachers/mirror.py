"""A remote teacher's view of the server's env, rebuilt from what the teacher API sends.

`studio teach` runs the very ``SimulatedTeacher`` and oracles that `studio simulate` runs. Those
read the true state from an env; over the API the teacher gets the state as a vector each step
(``info["state"]``) and, once per episode, what does not change within it (``teacher_context``:
CarRacing's track). ``MirrorEnv`` holds a local, never-stepped env of the same id and writes
the received state into it, so an oracle reads exactly the numbers it would read on the server.

    pendulum, mountaincar   env.unwrapped.state = state (the exact float64 physics state)
    carracing               a stand-in with the episode's track and the car's pose and velocity
    any other gymnasium id  env.unwrapped.set_state(state) where the env has that method, else
                            env.unwrapped.state = state where the observation is that attribute
                            (checked after a reset); an env that is neither is refused, because
                            its oracle would read numbers that mean something else (Pendulum-v1
                            observes cos, sin and velocity but stores angle and velocity)
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from studio.core.errors import StudioError
from studio.envs import ImageObservation, make_env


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
        _, info = self.local.reset(seed=0)
        unwrapped = self.local.env.unwrapped
        self._racing = hasattr(unwrapped, "track") and hasattr(unwrapped, "car")
        self._setter = getattr(unwrapped, "set_state", None)
        if not self._racing and not callable(self._setter):
            self._setter = None
            self._check_state_is_observation(unwrapped, info["state"])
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
        if self._setter is not None:
            self._setter(state.copy())
        else:
            self.local.env.unwrapped.state = state.copy()
        self._view = self.local.env

    def _check_state_is_observation(self, unwrapped, sent: np.ndarray) -> None:
        """Refuse an env whose state vector (what the server sends) is not its ``state`` attribute."""
        how = (
            "give the env a set_state(vector) method that sets it from the vector the server sends "
            "(info['state'], by default its observation)"
        )
        if not hasattr(unwrapped, "state"):
            raise StudioError(f"env {self.name!r} keeps no 'state' attribute to mirror, so its oracle cannot run remotely: {how}")
        try:
            kept = np.asarray(unwrapped.state, dtype=np.float64)
        except (TypeError, ValueError):
            kept = None
        if kept is None or kept.shape != np.shape(sent) or not np.allclose(kept, sent):
            raise StudioError(
                f"env {self.name!r}: the state the server sends (shape {np.shape(sent)}) is not the env's own "
                f"'state' attribute (shape {None if kept is None else kept.shape}), so writing one into the other "
                f"would give the oracle the wrong numbers: {how}"
            )

    def close(self) -> None:
        self.local.close()
