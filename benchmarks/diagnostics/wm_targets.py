"""What should the world model's decoder predict? The frame targets side by side, offline, with
copying the current frame as the yardstick.

    python benchmarks/diagnostics/wm_targets.py [--env pendulum] [--targets frame,delta,warp] [--iterations 1000]
        [--eval-every 250] [--episodes 20] [--lr 5e-4] [--workers 2] [--record]

A target may name an encoder after a plus sign (``delta+keypoints``: `--wm-target delta --encoder
keypoints`); without one it is the paper's convolutions.

The frames come from the oracle with a noisy hand (30 % of the steps a random held action, so the
system moves through its states), ``--episodes`` for training and 3 held-out episodes on other env
seeds; they are collected once per env and cached in $TMPDIR. Each target trains a fresh network
(one torch thread, the default 20 sequences of 10 steps, last-step loss, Adam) for
``--iterations``. At every ``--eval-every`` iterations the actor's own path predicts each
held-out step's next frame (the LSTM state carried from the episode start, as in simulate's
evaluation) and the next-frame error is scored beside copying the current frame and the mean
frame (``studio.learners.world_model.PredictionQuality``). A ratio wm / copy below 1 means the
model predicts the motion better than "nothing moves".

Where the env keeps its true state as ``env.unwrapped.state`` (Push-T: the agent's x, y, the
block's x, y, angle), the end also probes the features: a ridge regression from the state
representation the policy reads, s_t, to each state variable, fitted on 10 training episodes and
scored (R2) on the held-out ones. R2 near 1 means a linear read-out, the policy head's first layer,
finds where things are.

It answers a question about the network, not about teaching: the data are the oracle's, not an
agent's, so the figures of a simulate run (``wm_eval_loss``, ``copy_eval_loss`` in summary.json)
remain the test that counts.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

SECTION = "World-model targets (`benchmarks/diagnostics/wm_targets.py`)"
HEADER = ["date", "command", "machine", "env", "target", "wm / copy at each evaluation (iterations)", "wm, copy at the end", "seconds"]


def true_state(env) -> np.ndarray | None:
    state = getattr(env.unwrapped, "state", None)
    return None if state is None or callable(state) else np.asarray(state, np.float32).ravel()


def collect(env_name: str, episodes: int, seed: int, noise: float = 0.3) -> list[tuple[np.ndarray, ...]]:
    """``episodes`` of (frames (T+1, 64, 64), normalised actions (T, A), true states (T+1, S) or an
    empty array) from a noisy oracle."""
    from studio.envs import make_env
    from studio.teachers.oracles import load_oracle

    env = make_env(env_name)
    oracle = load_oracle(None, env_name)
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    data = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed * 1000 + episode)
        frames, actions, states = [obs], [], [true_state(env)]
        held = rng.uniform(-1, 1, size=low.shape)
        done = False
        while not done:
            action = 2 * (np.asarray(oracle(env.env), np.float64) - low) / (high - low) - 1
            if rng.random() < 0.1:
                held = rng.uniform(-1, 1, size=low.shape)
            action = np.clip(held if rng.random() < noise else action, -1, 1).astype(np.float32)
            obs, _, terminated, truncated, _ = env.step(low + (action + 1) / 2 * (high - low))
            frames.append(obs)
            actions.append(action)
            states.append(true_state(env))
            done = terminated or truncated
        states = np.array(states, np.float32) if states[0] is not None else np.zeros((0,), np.float32)
        data.append((np.array(frames, np.float32), np.array(actions, np.float32), states))
    env.close()
    return data


def dataset(env_name: str, episodes: int) -> tuple[list, list]:
    cache = Path(tempfile.gettempdir()) / f"studio-wm-targets-{env_name}-{episodes}-states.npz"
    if cache.exists():
        saved = np.load(cache, allow_pickle=True)
        return list(saved["train"]), list(saved["held"])
    train, held = collect(env_name, episodes, seed=1), collect(env_name, 3, seed=2)
    np.savez(cache, train=np.array(train, dtype=object), held=np.array(held, dtype=object))
    return train, held


def held_out_quality(network, held: list) -> dict:
    from studio.learners.world_model import PredictionQuality
    from studio.model import Actor

    quality = PredictionQuality(reconstructs=not network.recurrent)
    actor = Actor(network)
    for frames, actions, _ in held:
        actor.reset()
        for t in range(len(actions)):
            actor.act(frames[t])
            quality.add(frames[t], actor.commit(actions[t], predict=True), frames[t + 1])
    return quality.losses()


def policy_features(network, episodes: list) -> tuple[np.ndarray, np.ndarray]:
    """s_t, what the policy reads at each step (the actor's path), beside the true state then."""
    from studio.model import Actor

    actor, features, states = Actor(network), [], []
    for frames, actions, truth in episodes:
        actor.reset()
        for t in range(len(actions)):
            actor.act(frames[t])
            features.append(network.represent(actor._z, actor.state.h)[0].numpy().copy())
            states.append(truth[t])
            actor.commit(actions[t])
    return np.array(features), np.array(states)


def ridge_r2(train: tuple, test: tuple, penalties=(1.0, 10.0, 100.0, 1000.0, 10000.0)) -> list[float]:
    """Per state variable, the held-out R2 of the best ridge read-out from the features."""
    (x, y), (xt, yt) = train, test
    mean, scale = x.mean(0), x.std(0) + 1e-6
    x, xt = (x - mean) / scale, (xt - mean) / scale
    x, xt = np.c_[x, np.ones(len(x))], np.c_[xt, np.ones(len(xt))]
    best = np.full(y.shape[1], -np.inf)
    for penalty in penalties:
        weights = np.linalg.solve(x.T @ x + penalty * np.eye(x.shape[1]), x.T @ y)
        residual = ((xt @ weights - yt) ** 2).sum(0)
        best = np.maximum(best, 1 - residual / ((yt - yt.mean(0)) ** 2).sum(0))
    return [round(float(r), 3) for r in best]


def train_target(args) -> list[dict]:
    """One target's curve: held-out losses every ``eval_every`` iterations."""
    import torch

    from studio.core.config import ModelConfig, WorldModelConfig
    from studio.model import Network

    torch.set_num_threads(1)
    train, held = dataset(args.env, args.episodes)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    target, _, encoder = args.target.partition("+")
    network = Network(ModelConfig(wm_target=target, encoder=encoder or "conv"), action_dim=train[0][1].shape[1])
    optimizer = torch.optim.Adam(network.world_model_parameters(), lr=args.lr, fused=True)
    config = WorldModelConfig()
    steps, batch = config.sequence_length, config.batch_sequences
    started, rows = time.perf_counter(), []
    for iteration in range(args.iterations + 1):
        if iteration % args.eval_every == 0 or iteration == args.iterations:
            with torch.no_grad():
                row = held_out_quality(network, held)
            rows.append({**row, "iteration": iteration, "seconds": round(time.perf_counter() - started, 1)})
            print(json.dumps({"target": args.target, **rows[-1]}), flush=True)
        if iteration == args.iterations:
            break
        windows = []
        for _ in range(batch):
            episode_frames, episode_actions, _ = train[rng.integers(len(train))]
            start = rng.integers(0, len(episode_actions) - steps + 1)
            windows.append((episode_frames[start : start + steps + 1], episode_actions[start : start + steps]))
        frames = torch.as_tensor(np.array([f for f, _ in windows]))
        actions = torch.as_tensor(np.array([a for _, a in windows]))
        with network.training_precision():
            loss = network.world_model_loss(frames, actions, config.loss_steps)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    if len(train[0][2]):
        with torch.no_grad():
            rows[-1]["probe_r2"] = ridge_r2(policy_features(network, train[:10]), policy_features(network, held))
        print(json.dumps({"target": args.target, "probe_r2": rows[-1]["probe_r2"]}), flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--env", default="pendulum")
    parser.add_argument("--targets", default="frame,delta,warp", help="comma-separated --wm-target values, each with +ENCODER if not conv")
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--eval-every", type=int, default=250)
    parser.add_argument("--episodes", type=int, default=20, help="training episodes (the oracle's, noisy)")
    parser.add_argument("--lr", type=float, default=5e-4, help="Adam's learning rate (simulate's default)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2, help="targets trained at a time, one process each (nice 19)")
    parser.add_argument("--record", action="store_true", help="append a row per target to benchmarks/results/records.md")
    parser.add_argument("--target", help=argparse.SUPPRESS)  # one target, in a worker process
    args = parser.parse_args()
    if args.target:
        print("RESULT " + json.dumps(train_target(args)), flush=True)
        return
    dataset(args.env, args.episodes)  # collect once, before the workers read the cache
    targets = args.targets.split(",")
    forwarded = [a for a in sys.argv[1:] if not a.startswith("--record")]
    pending, running, results = list(targets), [], {}
    while pending or running:
        while pending and len(running) < args.workers:
            target = pending.pop(0)
            argv = [sys.executable, __file__, *forwarded, "--target", target]
            running.append((target, subprocess.Popen(argv, stdout=subprocess.PIPE, text=True, preexec_fn=lambda: os.nice(19))))
        target, process = running.pop(0)
        out, _ = process.communicate()
        for line in out.splitlines():
            if line.startswith("RESULT "):
                results[target] = json.loads(line[len("RESULT ") :])
            else:
                print(line, flush=True)
    command = "python benchmarks/diagnostics/wm_targets.py " + " ".join(a for a in sys.argv[1:])
    from record import append_row, machine

    date, host = f"{datetime.now(UTC):%Y-%m-%d}", machine()
    for target in targets:
        rows = results.get(target)
        if not rows:
            print(f"{target}: FAILED")
            continue
        ratios = ", ".join(f"{r['wm_eval_loss'] / r['copy_eval_loss']:.2f} ({r['iteration']})" for r in rows)
        end = rows[-1]
        figures = f"{end['wm_eval_loss']:.2e}, {end['copy_eval_loss']:.2e}"
        if "probe_r2" in end:
            figures += f"; probe R2 {end['probe_r2']}"
        print(f"{args.env} {target}: wm/copy {ratios}; end {figures}; {end['seconds']:.0f} s")
        if args.record:
            append_row(SECTION, HEADER, [date, f"`{command}`", host, args.env, target, ratios, figures, f"{end['seconds']:.0f}"])


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: record.py
    main()
