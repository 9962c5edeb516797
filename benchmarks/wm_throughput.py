"""World-model training throughput: alone, and in a background thread beside a 20 Hz control loop.

The second figure sets `studio simulate`'s default budget (world-model iterations per env step,
``studio.config.REALTIME_WM_UPDATES_PER_STEP``): a simulated run then gets the training a human
session of the same length would get from `studio serve`'s learner thread.

    python benchmarks/wm_throughput.py [--seconds 60] [--no-record]

The control loop here does what serve's does each step (actor act + commit with the predicted
frame, env step with render, a JPEG encode of the two images for the browser); the learner
thread runs the pendulum's D-COACH settings on every step (a correction on every 4th step, the
early feedback rate of the simulated teacher; replay as configured) and trains the world model
with all the time that is left. Appends a row to BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
import torch

os.environ.setdefault("XDG_RUNTIME_DIR", "/tmp")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from record import append_row  # noqa: E402

from studio.buffers import History  # noqa: E402
from studio.config import ModelConfig, WorldModelConfig, task_defaults  # noqa: E402
from studio.envs import make_env  # noqa: E402
from studio.learners import DCoach, PolicyStep, WorldModelTrainer  # noqa: E402
from studio.model import Actor, Network  # noqa: E402


def fill_buffer(trainer: WorldModelTrainer, env, steps: int, rng: np.random.Generator) -> None:
    obs, _ = env.reset(seed=0)
    trainer.buffer.start_episode(obs)
    for _ in range(steps):
        action = rng.uniform(-1, 1, env.action_dim).astype(np.float32)
        obs, _, terminated, truncated, _ = env.step(action)
        trainer.buffer.add(action, obs)
        if terminated or truncated:
            obs, _ = env.reset()
            trainer.buffer.start_episode(obs)


def standalone(trainer: WorldModelTrainer, seconds: float, loss_steps: str) -> float:
    """World-model iterations per second, one torch thread, nothing else running."""
    trainer.config = WorldModelConfig(loss_steps=loss_steps)
    trainer.train(2)
    start, count = time.perf_counter(), 0
    while time.perf_counter() - start < seconds:
        trainer.train(1)
        count += 1
    return count / (time.perf_counter() - start)


def realtime(network: Network, trainer: WorldModelTrainer, seconds: float) -> dict:
    """A 20 Hz control loop thread and a learner thread, as in studio serve."""
    env = make_env("pendulum")
    learner = DCoach(network=network, config=task_defaults("pendulum").dcoach, history=10, rng=np.random.default_rng(1))
    history = History(10, env.action_dim)
    steps_queue: list[PolicyStep] = []
    lock = threading.Lock()
    stop = threading.Event()
    periods: list[float] = []
    wm_iterations = [0]
    policy_updates = [0]

    def control_loop() -> None:
        actor = Actor(network)
        obs, _ = env.reset(seed=1)
        history.reset(obs)
        period, next_tick, last = 0.05, time.perf_counter(), None
        step = 0
        while not stop.is_set():
            now = time.perf_counter()
            if last is not None:
                periods.append(now - last)
            last = now
            action = actor.act(obs)
            predicted = actor.commit(action, predict=True)
            obs, _, terminated, truncated, _ = env.step(action)
            cv2.imencode(".jpg", env.last_frame)
            cv2.imencode(".jpg", cv2.resize((predicted * 255).astype(np.uint8), (256, 256)))
            step += 1
            frames, actions, valid = history.snapshot()
            feedback = np.full(1, 1.0 if step % 4 == 0 else 0.0, dtype=np.float32)
            with lock:
                steps_queue.append(PolicyStep(frames, actions, valid, action, feedback, step))
            history.push(action, obs)
            if terminated or truncated:
                obs, _ = env.reset()
                actor.reset()
                history.reset(obs)
            next_tick += period
            time.sleep(max(0.0, next_tick - time.perf_counter()))

    def learner_loop() -> None:
        while not stop.is_set():
            with lock:
                pending = steps_queue[:]
                steps_queue.clear()
            for item in pending:
                learner.update(item)
            trainer.train(1)
            wm_iterations[0] += 1
        policy_updates[0] = learner.updates

    threads = [threading.Thread(target=control_loop), threading.Thread(target=learner_loop)]
    start = time.perf_counter()
    for t in threads:
        t.start()
    time.sleep(seconds)
    stop.set()
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - start
    p = np.array(periods) * 1000
    return {
        "wm_per_second": wm_iterations[0] / elapsed,
        "wm_per_step": wm_iterations[0] / elapsed / 20.0,
        "policy_updates_per_second": policy_updates[0] / elapsed,
        "period_p50_ms": float(np.percentile(p, 50)),
        "period_p99_ms": float(np.percentile(p, 99)),
        "period_max_ms": float(p.max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="duration of the real-time phase")
    parser.add_argument("--no-record", action="store_true", help="do not append a row to BENCHMARKS.md")
    args = parser.parse_args()
    torch.set_num_threads(1)
    sys.setswitchinterval(0.001)
    torch.manual_seed(0)
    env = make_env("pendulum")
    network = Network(ModelConfig(), env.action_dim)
    trainer = WorldModelTrainer(network=network, config=WorldModelConfig(), rng=np.random.default_rng(0))
    fill_buffer(trainer, env, 1200, np.random.default_rng(0))
    alone_last = standalone(trainer, 15, "last")
    alone_all = standalone(trainer, 15, "all")
    trainer.config = WorldModelConfig()
    rt = realtime(network, trainer, args.seconds)
    figures = (
        f"alone: {alone_last:.2f} it/s = {alone_last * 20:.0f} seq/s (last-step loss), {alone_all:.2f} it/s (all-step loss); "
        f"beside the 20 Hz loop and {rt['policy_updates_per_second']:.1f} D-COACH updates/s: {rt['wm_per_second']:.2f} it/s = {rt['wm_per_step']:.3f} per step; "
        f"loop period p50/p99/max {rt['period_p50_ms']:.1f}/{rt['period_p99_ms']:.1f}/{rt['period_max_ms']:.1f} ms"
    )
    print(figures)
    if not args.no_record:
        append_row(
            "World-model throughput (`benchmarks/wm_throughput.py`)",
            ["date", "command", "machine", "figures"],
            [f"{datetime.now(timezone.utc):%Y-%m-%d}", f"`python benchmarks/wm_throughput.py --seconds {args.seconds:g}`",
             f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}", figures],
        )


if __name__ == "__main__":
    main()
