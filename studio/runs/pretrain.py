"""`studio pretrain`: a world model trained on the agent's own exploration, with no teacher.

    exploration noise (Ornstein-Uhlenbeck, held random or uniform) -> a_t -> env.step -> o_{t+1}
        -> the trainer's SequenceBuffer; each step buys ``updates_per_step`` iterations (fractions
        accumulate) of simulate's WorldModelTrainer, on the same network and loss
    at the end: the next-frame error on held-out episodes (simulate's evaluation env seeds, the
        same kind of exploration from their own random streams), beside copying the frame, the
        mean frame and the untrained network on the very same frames

The paper's world model starts from nothing while the teacher teaches; this is an extension, for
a run that starts from one (``--world-model FILE`` on simulate and serve, see
``studio.runtime.world_model_io``). One torch thread, every random stream seeded from ``seed``:
the same command gives the same file.

Output: one torch file that loads with ``weights_only=True``::

    format         "studio-world-model-1"
    state_dict     the world-model parameters (no policy head)
    model          the ModelConfig it was made with (checked against the run that loads it)
    action_dim, env, episode_steps, steps, seed, noise, world_model (WorldModelConfig), wm_updates
    quality        wm_eval_loss, copy_eval_loss, mean_eval_loss, untrained_wm_eval_loss, eval_frames
"""

from __future__ import annotations

import dataclasses
import math
import sys

import numpy as np
import torch

from studio.core.config import PretrainConfig  # the command's config lives with the others (no torch to build the CLI)

HELD_OUT_STREAM = 5  # the held-out episodes' exploration: np.random.default_rng([k, HELD_OUT_STREAM])
PROGRESS_EVERY = 50


class Exploration:
    """The exploration actions in [-1, 1]^action_dim (see ``PretrainConfig.noise``).

    Args:
        kind, scale, steps: ``PretrainConfig.noise``, ``noise_scale``, ``noise_steps``.
        action_dim: action dimensions.
        rng: draws every action.
    """

    def __init__(self, kind: str, *, scale: float, steps: float, action_dim: int, rng: np.random.Generator) -> None:
        self.kind, self.scale, self.steps, self.action_dim, self.rng = kind, scale, steps, action_dim, rng
        self.reset()

    def reset(self) -> None:
        """An episode starts: the OU process at a draw from its stationary spread, a new held action."""
        self.action = np.clip(self.rng.normal(0, self.scale, self.action_dim), -1, 1) if self.kind == "ou" else self._uniform()
        self.left = self._hold()

    def _uniform(self) -> np.ndarray:
        return self.rng.uniform(-self.scale, self.scale, self.action_dim)

    def _hold(self) -> int:
        return int(self.rng.geometric(1.0 / self.steps))

    def __call__(self) -> np.ndarray:
        """This step's action (float32)."""
        if self.kind == "uniform":
            self.action = self._uniform()
        elif self.kind == "held":
            if self.left <= 0:
                self.action, self.left = self._uniform(), self._hold()
            self.left -= 1
        else:
            drift = -self.action / self.steps
            self.action = np.clip(
                self.action + drift + self.scale * math.sqrt(2.0 / self.steps) * self.rng.normal(size=self.action_dim), -1, 1
            )
        return self.action.astype(np.float32)


def exploration(config: PretrainConfig, action_dim: int, rng: np.random.Generator) -> Exploration:
    return Exploration(config.noise, scale=config.noise_scale, steps=config.noise_steps, action_dim=action_dim, rng=rng)


def held_out_quality(network, env, config: PretrainConfig) -> dict:
    """The world model's next-frame error on ``config.eval_episodes`` held-out episodes (simulate's
    evaluation env seeds, exploration from their own streams: the same frames for every network
    and every pretrain seed), beside copying the frame and the mean frame (``PredictionQuality``)."""
    from studio.learners.world_model import PredictionQuality
    from studio.model import Actor
    from studio.runtime.evaluation import EVAL_SEED_BASE

    quality = PredictionQuality(reconstructs=network.config.arch == "mless")
    actor = Actor(network, memory=config.model.actor_memory, window=config.world_model.sequence_length)
    for k in range(config.eval_episodes):
        noise = exploration(config, env.action_dim, np.random.default_rng([k, HELD_OUT_STREAM]))
        actor.reset()
        obs, _ = env.reset(seed=EVAL_SEED_BASE + k)
        done = False
        while not done:
            actor.act(obs)  # encodes the frame the prediction starts from
            action = noise()
            predicted = actor.commit(action, predict=True)
            next_obs, _, terminated, truncated, _ = env.step(action)
            quality.add(obs, predicted, next_obs)
            obs, done = next_obs, terminated or truncated
    return {**quality.losses(), "eval_frames": quality.count}


def pretrain(config: PretrainConfig, *, show_progress: bool = True) -> dict:
    """Explore and train; returns what ``studio.model.files.save_world_model`` writes (the world model's
    weights included)."""
    from tqdm import tqdm

    from studio import __version__
    from studio.core.threads import keep_freed_memory
    from studio.envs import make_env
    from studio.learners import WorldModelTrainer
    from studio.model import Network
    from studio.model.files import WORLD_MODEL_FORMAT, world_model_state

    torch.set_num_threads(1)  # one summation order: the same seed gives the same file
    keep_freed_memory()
    torch.manual_seed(config.seed)
    env = make_env(config.env, episode_steps=config.episode_steps)
    eval_env = make_env(config.env, episode_steps=config.episode_steps)
    try:
        network = Network(config.model, env.action_dim)
        untrained = held_out_quality(network, eval_env, config)
        trainer = WorldModelTrainer(network=network, config=config.world_model, rng=np.random.default_rng([config.seed, 1]))
        noise = exploration(config, env.action_dim, np.random.default_rng([config.seed, 4]))
        obs, _ = env.reset(seed=config.seed)
        trainer.buffer.start_episode(obs)
        owed = 0.0
        bar = tqdm(
            total=config.steps,
            unit="step",
            desc=f"pretrain {config.env} {config.model.arch} world model",
            disable=not show_progress,
            file=sys.stderr,
            smoothing=0.05,
        )
        for step in range(1, config.steps + 1):
            action = noise()
            obs, _, terminated, truncated, _ = env.step(action)
            trainer.buffer.add(action, obs)
            if terminated or truncated:
                obs, _ = env.reset()
                trainer.buffer.start_episode(obs)
                noise.reset()
            owed += config.world_model.updates_per_step
            if owed >= 1:
                whole = int(owed)
                owed -= whole
                trainer.train(whole)
            if step % PROGRESS_EVERY == 0 or step == config.steps:
                bar.update(step - bar.n)
                bar.set_postfix(wm_loss=f"{trainer.last_loss:.5f}", refresh=False)
        bar.close()
        trained = held_out_quality(network, eval_env, config)
    finally:
        env.close()
        eval_env.close()
    return {
        "format": WORLD_MODEL_FORMAT,
        "state_dict": world_model_state(network),
        "model": dataclasses.asdict(config.model),
        "action_dim": int(network.action_dim),
        "env": config.env,
        "episode_steps": config.episode_steps,
        "steps": config.steps,
        "seed": config.seed,
        "noise": {"kind": config.noise, "scale": config.noise_scale, "steps": config.noise_steps},
        "world_model": dataclasses.asdict(config.world_model),
        "wm_updates": trainer.iterations,
        "wm_last_loss": trainer.last_loss,
        "quality": {**trained, "untrained_wm_eval_loss": untrained["wm_eval_loss"]},
        "eval_episodes": config.eval_episodes,
        "studio": __version__,
        "torch": str(torch.__version__),
    }


def describe(saved: dict) -> str:
    """The held-out prediction quality, in one line."""
    q = saved["quality"]
    if saved["model"]["arch"] == "mless":
        verdict = "reconstructs the current frame (M-less), so it is not compared with copying it"
    else:
        verdict = ("beats" if q["wm_eval_loss"] < q["copy_eval_loss"] else "does not beat") + " copying the frame"
    return (
        f"held-out next-frame MSE over {q['eval_frames']} frames of {saved['eval_episodes']} episodes: world model "
        f"{q['wm_eval_loss']:.5f} (untrained {q['untrained_wm_eval_loss']:.5f}), copy the frame {q['copy_eval_loss']:.5f}, "
        f"mean frame {q['mean_eval_loss']:.5f}; it {verdict} ({saved['wm_updates']} iterations)"
    )
