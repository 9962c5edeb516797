"""The oracle teachers' returns from the true state, beside a uniform-random policy.

    python benchmarks/oracles.py [--episodes 10] [--task carracing] [--no-record]

Episodes use env seeds 0..N-1 of each task variant, each of its own length (400 steps, 1000 for
carracing, where every seed is a new track, 600 for conveyor). A task whose env declares success
rates (conveyor: orange selection, pear rejection) reports them too, pooled over the episodes.
Appends a row per task to benchmarks/results/records.md.
"""

from __future__ import annotations

import argparse
import os
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

os.environ.setdefault("XDG_RUNTIME_DIR", "/tmp")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from record import append_row, machine  # noqa: E402

from studio.envs import make_env  # noqa: E402
from studio.teachers import ORACLES  # noqa: E402


def episode(env, seed: int, choose) -> tuple[float, int, bool, dict]:
    """Return, steps, whether it ended by termination, and the last step's info."""
    env.reset(seed=seed)
    total, steps, done, terminated, info = 0.0, 0, False, False, {}
    while not done:
        _, reward, terminated, truncated, info = env.step(choose())
        total += reward
        steps += 1
        done = terminated or truncated
    return total, steps, terminated, info


def _pooled(runs: list, numerator: str, denominator: str) -> str:
    """numerator / denominator of the episodes' last-step info counters, summed over the episodes."""
    done = sum(info[numerator] for *_, info in runs)
    total = sum(info[denominator] for *_, info in runs)
    return f"{done / total:.3f} ({done}/{total})" if total else "n/a (0/0)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--task", choices=list(ORACLES), help="one task only (default: all)")
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()
    if args.task == "carracing" and args.episodes < 10:
        parser.error("carracing needs --episodes 10 or more: every seed is a different track")
    command = f"`python benchmarks/oracles.py --episodes {args.episodes}{f' --task {args.task}' if args.task else ''}`"
    for name, oracle in ORACLES.items():
        if args.task not in (None, name):
            continue
        env = make_env(name)
        rng = np.random.default_rng(0)
        taught = [episode(env, s, lambda: env.normalize_action(oracle(env.env))) for s in range(args.episodes)]
        random = [episode(env, s, lambda: rng.uniform(-1, 1, env.action_dim).astype(np.float32)) for s in range(args.episodes)]
        oracle_returns = np.array([r for r, *_ in taught])
        figures = (
            f"oracle return {oracle_returns.mean():.1f} (min {oracle_returns.min():.1f}, max {oracle_returns.max():.1f}); "
            f"random {np.mean([r for r, *_ in random]):.1f}"
        )
        if name == "mountaincar":
            figures += (
                f"; oracle reached the goal in {sum(t for _, _, t, _ in taught)}/{len(taught)} episodes, "
                f"mean {np.mean([s for _, s, _, _ in taught]):.0f} steps; random reached it in {sum(t for _, _, t, _ in random)}"
            )
        if name == "carracing":
            laps = sum(bool(info.get("lap_finished")) for *_, info in taught)
            figures += (
                f"; oracle finished the lap on {laps}/{len(taught)} tracks, mean {np.mean([s for _, s, _, _ in taught]):.0f} "
                f"steps; per track {', '.join(f'{r:.0f}' for r in oracle_returns)}"
            )
        for rate, counts in env.metadata.get("success_rates", {}).items():
            figures += f"; oracle {rate} {_pooled(taught, *counts)}, random {_pooled(random, *counts)}"
        print(f"{name}: {figures}")
        if not args.no_record:
            append_row(
                "Oracle teachers (`benchmarks/oracles.py`)",
                ["date", "command", "machine", "task", "figures"],
                [f"{datetime.now(UTC):%Y-%m-%d}", command, machine(), name, figures],
            )


if __name__ == "__main__":
    main()
