"""`studio eval`: run a trained policy alone again, and film it.

A policy comes from one of two places:

    a simulate run     OUT/networks/seed-N.pt, the network of each seed's last evaluation
    a served session   sessions/ID/checkpoints/gen-N/, the learner's last checkpoint

It is evaluated as `studio simulate` evaluates: no teacher, no learning, a fresh LSTM state at each
episode's start, on the same evaluation seeds, and, for a run or session with stages, in the stage it
ended in (that stage's env options and held dims). So evaluating a simulate run's network gives that
run's last evaluation returns again (with as many episodes as the run's ``--eval-episodes``).
``--video`` writes the full-colour scene of every episode as an mp4 (cv2's VideoWriter).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from studio.core.errors import StudioError

VIDEO_FPS = 20.0


@dataclass
class Policy:
    """A trained network and what it needs to act as it was evaluated."""

    network: object  # studio.model.Network
    env: str
    episode_steps: int | None
    actor_memory: str
    sequence_length: int
    name: str  # what it is, for the report: "seed 0 of runs/x", "session ID"
    recorded_returns: list[float] = field(default_factory=list)  # the run's own last evaluation, if any
    seed: int | None = None  # a simulate run's seed
    success_rates: dict = field(default_factory=dict)  # the env's (conveyor's) rates, set by evaluate()
    stages: tuple[tuple[str, int | None], ...] = ()  # a staged run's or session's plan (CurriculumConfig.stages)
    stage: int = -1  # the stage it acts in (held dims, env options): a run's last, a session's current


def load_policies(source: str, *, sessions: Path, seed: int | None = None) -> list[Policy]:
    """The policies ``source`` names: a simulate output folder (every seed's, or ``seed``'s),
    a session folder, or a session id under ``sessions``."""
    path = Path(source)
    if path.is_dir() and (path / "summary.json").exists():
        return _run_policies(path, seed)
    if path.is_dir() and (path / "session.json").exists():
        return [_session_policy(path)]
    if seed is not None:
        raise StudioError("--seed picks a seed of a simulate run; a session has one policy")
    from studio.sessions.catalog import session_folder

    if path.is_dir():
        raise StudioError(f"{source} is neither a simulate output folder (summary.json) nor a session folder (session.json)")
    return [_session_policy(session_folder(sessions, source))]


def _run_policies(folder: Path, seed: int | None) -> list[Policy]:
    from studio.model.files import load_network

    files = sorted((folder / "networks").glob("seed-*.pt"), key=lambda p: int(p.stem[5:]) if p.stem[5:].isdigit() else -1)
    if seed is not None:
        files = [p for p in files if p.stem == f"seed-{seed}"]
    if not files:
        which = f"for seed {seed} " if seed is not None else ""
        raise StudioError(
            f"{folder} holds no saved network {which}(networks/seed-N.pt); runs of studio simulate save them from this version on"
        )
    policies = []
    for file in files:
        network, saved = load_network(file)
        network.eval()
        stages = tuple((str(name), int(steps)) for name, steps in saved.get("stages", ()))
        policies.append(
            Policy(
                network,
                saved["env"],
                saved["episode_steps"],
                saved["model"]["actor_memory"],
                saved["sequence_length"],
                f"seed {saved['seed']} of {folder}",
                saved["last_returns"],
                int(saved["seed"]),
                stages=stages,
            )
        )
    return policies


def _session_policy(folder: Path) -> Policy:
    from studio.core.config import serve_config_from_dict
    from studio.model import files
    from studio.sessions.catalog import read_metadata
    from studio.sessions.folder import CHECKPOINTS

    config = serve_config_from_dict(read_metadata(folder).get("config"))
    latest = files.latest(folder / CHECKPOINTS)
    if latest is None:
        raise StudioError(f"session {folder.name} has no checkpoint yet (one is written after each training episode)")
    state = files.read_checkpoint(latest)  # the session's own files
    network = state["network"]
    network.eval()
    stages = tuple(config.curriculum.stages) if config.curriculum is not None else ()
    return Policy(
        network,
        config.env,
        config.episode_steps,
        config.model.actor_memory,
        config.world_model.sequence_length,
        f"session {folder.name} (checkpoint at step {state['handled_step']})",
        stages=stages,
        stage=int(getattr(state.get("learner"), "stage", 0)) if stages else -1,
    )


class VideoWriter:
    """The scenes of an evaluation as one mp4 (the size of the first scene; cv2's mp4v codec)."""

    def __init__(self, path: Path, fps: float = VIDEO_FPS) -> None:
        self.path, self.fps = Path(path), fps
        self.frames = 0
        self._writer = None

    def __call__(self, scene: np.ndarray) -> None:
        import cv2

        frame = cv2.cvtColor(np.ascontiguousarray(scene, dtype=np.uint8), cv2.COLOR_RGB2BGR)
        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            height, width = frame.shape[:2]
            self._size = (width, height)
            self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, self._size)
            if not self._writer.isOpened():
                raise StudioError(f"cannot write the video {self.path} (cv2's mp4v writer did not open)")
        if (frame.shape[1], frame.shape[0]) != self._size:
            frame = cv2.resize(frame, self._size)
        self._writer.write(frame)
        self.frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()


def evaluate(policy: Policy, episodes: int, video: Path | None = None) -> tuple[list[float], int]:
    """The policy's returns on the first ``episodes`` evaluation seeds; the frames filmed.
    The env's success rates, where it declares some, go to ``policy.success_rates``."""
    from studio.core.config import ModelConfig, SimulateConfig, WorldModelConfig
    from studio.envs import make_env
    from studio.envs.stages import curriculum_for
    from studio.runtime.evaluation import evaluate_policy, success_rates

    config = SimulateConfig(
        env=policy.env,
        episode_steps=policy.episode_steps,
        model=ModelConfig(actor_memory=policy.actor_memory),
        world_model=WorldModelConfig(sequence_length=policy.sequence_length),
    )
    env = make_env(policy.env, episode_steps=policy.episode_steps)
    adjust = None
    if policy.stages:  # act as its stage does: that stage's env options and held dims, as simulate evaluated it
        curriculum = curriculum_for(env, policy.stages)
        index = policy.stage % len(curriculum.stages)
        if curriculum.stages[index].env_options:  # the declared stages come from the default env; remake it only if the stage's differs
            env.close()
            env = make_env(policy.env, episode_steps=policy.episode_steps, options=curriculum.stages[index].env_options)

        def adjust(action: np.ndarray) -> np.ndarray:
            return curriculum.apply(action, index)

    writer = VideoWriter(video) if video is not None else None
    finals: list[dict] = []
    try:
        returns = evaluate_policy(policy.network, env, episodes, config, scene=writer, finals=finals, adjust=adjust)
        policy.success_rates = success_rates(env, finals)
    finally:
        env.close()
        if writer is not None:
            writer.close()
    return returns, writer.frames if writer is not None else 0


def report(policies: list[Policy], results: list[list[float]]) -> dict:
    """JSON-ready: each policy's returns, its env's success rates (if any) and, for a simulate run,
    its recorded last evaluation."""
    rows = []
    for policy, returns in zip(policies, results):
        row = {"policy": policy.name, "env": policy.env, "returns": returns, "return_mean": float(np.mean(returns)), **policy.success_rates}
        if policy.recorded_returns:
            row["recorded_returns"] = policy.recorded_returns
        rows.append(row)
    return {"policies": rows}
