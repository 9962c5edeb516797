"""What should the world model's decoder predict? The frame targets side by side, offline, with
copying the current frame as the yardstick.

    python benchmarks/diagnostics/wm_targets.py [--env pendulum] [--targets frame,delta,warp] [--iterations 1000]
        [--eval-every 250] [--episodes 20] [--lr 5e-4] [--workers 2] [--record]

The frames come from the oracle with a noisy hand (30 % of the steps a random held action, so the
system moves through its states), ``--episodes`` for training and 3 held-out episodes on other env
seeds; they are collected once per env and cached in $TMPDIR. Each target trains a fresh network
(one torch thread, the default 20 sequences of 10 steps, last-step loss, Adam) for
``--iterations``. At every ``--eval-every`` iterations the actor's own path predicts each
held-out step's next frame (the LSTM state carried from the episode start, as in simulate's
evaluation) and the next-frame error is scored beside copying the current frame and the mean
frame (``studio.learners.world_model.PredictionQuality``). A ratio wm / copy below 1 means the
model predicts the motion better than "nothing moves".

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


def collect(env_name: str, episodes: int, seed: int, noise: float = 0.3) -> list[tuple[np.ndarray, np.ndarray]]:
    """``episodes`` of (frames (T+1, 64, 64), normalised actions (T, A)) from a noisy oracle."""
    from studio.envs import make_env
    from studio.teachers.oracles import load_oracle

    env = make_env(env_name)
    oracle = load_oracle(None, env_name)
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    data = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed * 1000 + episode)
        frames, actions = [obs], []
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
            done = terminated or truncated
        data.append((np.array(frames, np.float32), np.array(actions, np.float32)))
    env.close()
    return data


def dataset(env_name: str, episodes: int) -> tuple[list, list]:
    cache = Path(tempfile.gettempdir()) / f"studio-wm-targets-{env_name}-{episodes}.npz"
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
    for frames, actions in held:
        actor.reset()
        for t in range(len(actions)):
            actor.act(frames[t])
            quality.add(frames[t], actor.commit(actions[t], predict=True), frames[t + 1])
    return quality.losses()


def train_target(args) -> list[dict]:
    """One target's curve: held-out losses every ``eval_every`` iterations."""
    import torch

    from studio.core.config import ModelConfig, WorldModelConfig
    from studio.model import Network

    torch.set_num_threads(1)
    train, held = dataset(args.env, args.episodes)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    network = Network(ModelConfig(wm_target=args.target), action_dim=train[0][1].shape[1])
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
            episode_frames, episode_actions = train[rng.integers(len(train))]
            start = rng.integers(0, len(episode_actions) - steps + 1)
            windows.append((episode_frames[start : start + steps + 1], episode_actions[start : start + steps]))
        frames = torch.as_tensor(np.array([f for f, _ in windows]))
        actions = torch.as_tensor(np.array([a for _, a in windows]))
        with network.training_precision():
            loss = network.world_model_loss(frames, actions, config.loss_steps)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--env", default="pendulum")
    parser.add_argument("--targets", default="frame,delta,warp", help="comma-separated --wm-target values")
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
        print(f"{args.env} {target}: wm/copy {ratios}; end {figures}; {end['seconds']:.0f} s")
        if args.record:
            append_row(SECTION, HEADER, [date, f"`{command}`", host, args.env, target, ratios, figures, f"{end['seconds']:.0f}"])


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: record.py
    main()
