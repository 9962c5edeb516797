"""The policy evaluated alone, as `studio simulate`, a lockstep session and `studio eval` evaluate it.

No teacher and no learning: the actor acts from a fresh LSTM state at each episode, on the fixed
evaluation env seeds ``EVAL_SEED_BASE + k`` (the same for every run, so curves compare). The oracle
and a uniform-random policy on the same seeds give the normalisation's 1 and 0
(``reference_returns``, ``studio.results.curves.normalize``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections.abc import Callable

import numpy as np

from studio.core.config import SimulateConfig
from studio.core.errors import StudioError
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


REFERENCE_NICE = 19  # the page's reference lines are worked out at the lowest priority, in a child process
STOPPED = object()  # what ``references_in_a_child`` returns once it was told to stop
REFERENCE_POLL = 0.2  # seconds between the waiting thread's looks at the child process and at stop


def references_in_a_child(env: str, episode_steps: int | None, stop: threading.Event) -> dict | None:
    """The expert's (the oracle's) and a random policy's mean returns on simulate's evaluation seeds,
    the same 1 and 0 that simulate normalises by (for the page's return curve); None for an env
    without an oracle; ``STOPPED``
    once ``stop`` is set.

    They are worked out in a child process at nice 19: its thousands of rendered env steps would
    otherwise hold the server's GIL in short bursts for minutes, and a low-priority thread that the
    CPU scheduler pauses while it holds the GIL stalls the control loop (measured: GIL waits of
    10-30 ms at the loop's wake-up, docs/history/real-time.md). The child runs in its own process
    group, so the Ctrl-C that stops `studio serve` in a terminal does not reach it (it would print a
    KeyboardInterrupt traceback from wherever it was); the server ends it."""
    command = [sys.executable, "-c", REFERENCE_CHILD, env, "" if episode_steps is None else str(episode_steps)]
    try:
        child = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, process_group=0)
    except OSError as exc:
        print(f"studio: the return curve has no reference lines: {exc}", file=sys.stderr)
        return None
    try:
        while not stop.is_set():
            try:
                out, err = child.communicate(timeout=REFERENCE_POLL)
            except subprocess.TimeoutExpired:
                continue
            lines = out.strip().splitlines()
            if child.returncode != 0 or not lines:
                why = (err.strip().splitlines() or [f"their process ended ({child.returncode})"])[-1]
                print(f"studio: the return curve has no reference lines: {why}", file=sys.stderr)
                return None
            kind, value = json.loads(lines[-1])
            if kind == "error":
                print(f"studio: the return curve has no reference lines: {value}", file=sys.stderr)
                return None
            return value
        return STOPPED
    finally:
        if child.poll() is None:
            child.terminate()
        try:
            child.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            child.kill()
            child.communicate()


REFERENCE_CHILD = "import studio.runtime.evaluation as e; e.reference_child()"


def reference_child() -> None:
    """The child process of ``references_in_a_child`` (``sys.argv``: the env and the episode steps,
    empty for the env's own): prints one JSON line, ["ok", dict or null] or ["error", text]."""
    os.nice(REFERENCE_NICE)
    env, episode_steps = sys.argv[1], int(sys.argv[2]) if sys.argv[2] else None
    try:
        result = ["ok", reference_returns(SimulateConfig(env=env, episode_steps=episode_steps))]
    except StudioError:  # no oracle for this env: no lines
        result = ["ok", None]
    except Exception as exc:  # a custom oracle that fails: no lines, and the session goes on
        result = ["error", f"{type(exc).__name__}: {exc}"]
    print(json.dumps(result), flush=True)
