"""The policy evaluated alone, as `studio simulate`, a lockstep session and `studio eval` evaluate it.

No teacher and no learning: the actor acts from a fresh LSTM state at each episode, on the fixed
evaluation env seeds ``EVAL_SEED_BASE + k`` (the same for every run, so curves compare). The oracle
and a uniform-random policy on the same seeds give the normalisation's 1 and 0
(``reference_returns``, ``studio.curves.normalize``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from studio.config import SimulateConfig
from studio.envs import ImageObservation, make_env, to_uint8
from studio.learners.world_model import PredictionQuality
from studio.model import Actor, Network
from studio.teachers import load_oracle

EVAL_SEED_BASE = 1_000_000  # evaluation episodes use env seeds EVAL_SEED_BASE + k, for every run


def episode_return(env: ImageObservation, seed: int, choose: Callable[[np.ndarray], np.ndarray], after=None) -> float:
    obs, _ = env.reset(seed=seed)
    total, done = 0.0, False
    while not done:
        action = choose(obs)
        obs, reward, terminated, truncated, _ = env.step(action)
        if after is not None:
            after(action)
        total += reward
        done = terminated or truncated
    return total


def make_actor(network: Network, config: SimulateConfig) -> Actor:
    return Actor(network, memory=config.model.actor_memory, window=config.world_model.sequence_length)


def evaluate_policy(
    network: Network,
    env: ImageObservation,
    episodes: int,
    config: SimulateConfig,
    scene: Callable[[np.ndarray], None] | None = None,
    quality: PredictionQuality | None = None,
    finals: list[dict] | None = None,
    adjust: Callable[[np.ndarray], np.ndarray] | None = None,
) -> list[float]:
    """Returns of the policy acting alone (fresh LSTM state each episode) on the fixed seeds.
    ``scene``, if given, receives the full-colour scene after each reset and after each step;
    ``quality`` collects the world model's predictions of these held-out frames (the returns are
    the same with or without it); ``finals``, if given, gets each episode's last info; ``adjust``
    turns the policy's action into the executed one (a stage's held dims, ``Curriculum.apply``)."""
    actor = make_actor(network, config)
    returns = []
    for k in range(episodes):
        actor.reset()
        obs, _ = env.reset(seed=EVAL_SEED_BASE + k)
        if scene is not None:
            scene(env.last_frame)
        total, done = 0.0, False
        while not done:
            action = actor.act(obs)
            if adjust is not None:
                action = adjust(action)
            previous = obs
            obs, reward, terminated, truncated, info = env.step(action)
            predicted = actor.commit(action, predict=quality is not None)
            if quality is not None:
                quality.add(previous, predicted, obs)
            if scene is not None:
                scene(env.last_frame)
            total += reward
            done = terminated or truncated
        returns.append(total)
        if finals is not None:
            finals.append(info)
    return returns


def success_rates(env: ImageObservation, finals: list[dict]) -> dict:
    """The rates the env declares in ``metadata["success_rates"]`` (name -> (numerator, denominator),
    two info counters that add up within an episode; conveyor: orange selection, pear rejection),
    pooled over the episodes' last infos. None where nothing was counted; {} for other envs."""
    rates = {}
    for name, (numerator, denominator) in env.metadata.get("success_rates", {}).items():
        total = sum(info.get(denominator, 0) for info in finals)
        rates[name] = float(sum(info.get(numerator, 0) for info in finals) / total) if total else None
    return rates


def evaluation_point(
    network: Network, env: ImageObservation, config: SimulateConfig, step: int, adjust: Callable[[np.ndarray], np.ndarray] | None = None
) -> dict:
    """One point of the curve: the returns, the prediction quality and the env's success rates
    (``success_rates``, only where the env declares some) on the evaluation episodes."""
    quality = PredictionQuality(reconstructs=config.model.arch == "mless")
    finals: list[dict] = []
    returns = evaluate_policy(network, env, config.eval_episodes, config, quality=quality, finals=finals, adjust=adjust)
    rates = success_rates(env, finals)
    return {"step": step, "returns": returns, **quality.losses(), **({"success_rates": rates} if rates else {})}


def preview_predictions(
    network: Network,
    env: ImageObservation,
    config: SimulateConfig,
    frames: int = 8,
    every: int = 6,
    adjust: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """Real next frames and the world model's predictions of them along an evaluation episode.

    Returns:
        (2, frames, 64, 64) uint8: row 0 what happened, row 1 what the model expected.
    """
    actor = make_actor(network, config)
    obs, _ = env.reset(seed=EVAL_SEED_BASE)
    real, predicted = [obs], [obs]  # the first column: the start frame, twice
    for t in range(frames * every):
        action = actor.act(obs)
        if adjust is not None:
            action = adjust(action)
        guess = actor.commit(action, predict=True)
        obs, _, terminated, truncated, _ = env.step(action)
        if t % every == every - 1:
            real.append(obs)
            predicted.append(guess)
        if terminated or truncated:
            break
    return to_uint8(np.stack([real, predicted]))


def reference_returns(config: SimulateConfig) -> dict:
    """Oracle and uniform-random returns on the evaluation seeds (the normalisation's 1 and 0).
    A served page has them worked out in a child process (studio.ui.app)."""
    env = make_env(config.env, episode_steps=config.episode_steps)
    oracle = load_oracle(config.oracle, config.env)
    oracle_returns, random_returns = [], []
    try:
        for k in range(config.eval_episodes):
            oracle_returns.append(episode_return(env, EVAL_SEED_BASE + k, lambda _: env.normalize_action(oracle(env.env))))
            rng = np.random.default_rng(k)
            random_returns.append(
                episode_return(env, EVAL_SEED_BASE + k, lambda _, rng=rng: rng.uniform(-1, 1, env.action_dim).astype(np.float32))
            )
    finally:
        env.close()
    return {"oracle_return": float(np.mean(oracle_returns)), "random_return": float(np.mean(random_returns))}
