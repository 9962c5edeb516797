"""The oracle teachers' returns from the true state, beside a uniform-random policy.

    python benchmarks/oracles.py [--episodes 10] [--no-record]

Episodes use env seeds 0..N-1 of each task variant (400-step episodes). Appends a row per task
to BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

os.environ.setdefault("XDG_RUNTIME_DIR", "/tmp")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from record import append_row  # noqa: E402

from studio.envs import make_env  # noqa: E402
from studio.teachers import ORACLES  # noqa: E402


def episode(env, seed: int, choose) -> tuple[float, int, bool]:
    env.reset(seed=seed)
    total, steps, done, terminated = 0.0, 0, False, False
    while not done:
        _, reward, terminated, truncated, _ = env.step(choose())
        total += reward
        steps += 1
        done = terminated or truncated
    return total, steps, terminated


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()
    for name, oracle in ORACLES.items():
        env = make_env(name)
        rng = np.random.default_rng(0)
        taught = [episode(env, s, lambda: env.normalize_action(oracle(env.env))) for s in range(args.episodes)]
        random = [episode(env, s, lambda: rng.uniform(-1, 1, env.action_dim).astype(np.float32)) for s in range(args.episodes)]
        oracle_returns = np.array([r for r, _, _ in taught])
        figures = (f"oracle return {oracle_returns.mean():.1f} (min {oracle_returns.min():.1f}, max {oracle_returns.max():.1f}); "
                   f"random {np.mean([r for r, _, _ in random]):.1f}")
        if name == "mountaincar":
            figures += (f"; oracle reached the goal in {sum(t for _, _, t in taught)}/{len(taught)} episodes, "
                        f"mean {np.mean([s for _, s, _ in taught]):.0f} steps; random reached it in {sum(t for _, _, t in random)}")
        print(f"{name}: {figures}")
        if not args.no_record:
            append_row("Oracle teachers (`benchmarks/oracles.py`)", ["date", "command", "machine", "task", "figures"],
                       [f"{datetime.now(timezone.utc):%Y-%m-%d}", f"`python benchmarks/oracles.py --episodes {args.episodes}`",
                        f"{platform.machine()}, {os.cpu_count()} cores", name, figures])


if __name__ == "__main__":
    main()
