"""What one policy update and one weight snapshot cost the learner, today's path beside autograd's.

    python benchmarks/policy_update.py [--rounds 5] [--updates 100] [--no-record]

A D-COACH learner on the default network (one torch thread, nothing else of studio's running)
fits stored corrections whose features are cached, so only the update itself is timed:

    fused     ``PolicyHead.sgd_step``: the gradient in a few passes, each weight updated in place
    autograd  ``loss.backward()`` and ``torch.optim.SGD``: every gradient materialised, then applied

at batch 1 (a correction's own update) and batch 8 (D-COACH's replay mini-batch). Then the learner
thread's snapshot for the actor: a copy of every weight, beside a copy of the policy only (what a
correction's publish now copies; the world model's copies are kept from the last snapshot). Each
figure is the median of --rounds rounds, the variants taken in turn in each round. Appends a row to
benchmarks/results/records.md.

The mix that `studio simulate`'s cost table charges as one ``policy_update_ms``: on the pendulum a
correction costs one update at batch 1 and one at 8, and every step one more at 8; with a fifth of
the steps corrected that is 0.2 updates at batch 1 for 1.2 at batch 8. The weighted ratio of fused to
autograd is printed for that mix.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

MIX = {1: 0.2, 8: 1.2}  # updates per step at each batch size, pendulum D-COACH with a fifth of the steps corrected


def make_learner(seed: int):
    from studio.core.config import DCoachConfig, ModelConfig, WorldModelConfig
    from studio.learners import DCoach
    from studio.model import Network

    torch.manual_seed(seed)
    network = Network(ModelConfig(), 1)
    learner = DCoach(
        network=network,
        config=DCoachConfig(),
        history=WorldModelConfig().sequence_length,
        rng=np.random.default_rng(seed),
        feature_refresh=10**9,
    )
    rng = np.random.default_rng(seed)
    tau = WorldModelConfig().sequence_length
    for _ in range(64):
        learner.buffer.add(
            rng.integers(0, 255, (tau + 1, 64, 64), dtype=np.uint8),
            np.zeros((tau, 1), np.float32),
            np.ones(tau, np.float32),
            rng.uniform(-1, 1, 1).astype(np.float32),
        )
    learner.states(np.arange(64))  # every row's features cached: the updates below time the fit alone
    return learner


def time_updates(learner, batch: int, fused: bool, updates: int, rng: np.random.Generator) -> float:
    """Milliseconds per update."""
    learner.fused = fused
    rows = [rng.choice(64, batch, replace=False) for _ in range(updates)]
    learner._fit(rows[0])
    started = time.perf_counter()
    for indices in rows:
        learner._fit(indices)
    return (time.perf_counter() - started) / updates * 1000.0


def time_copies(network, policy_only: bool, repeats: int) -> float:
    """Milliseconds per snapshot copy."""
    started = time.perf_counter()
    for _ in range(repeats):
        with torch.no_grad():
            _ = {
                name: tensor.detach().clone()
                for name, tensor in network.state_dict().items()
                if not policy_only or name.startswith("policy.")
            }
    return (time.perf_counter() - started) / repeats * 1000.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=5, help="rounds; each figure is their median")
    parser.add_argument("--updates", type=int, default=100, help="updates per variant and round")
    parser.add_argument("--no-record", action="store_true", help="do not append a row to benchmarks/results/records.md")
    args = parser.parse_args()
    if args.rounds < 1 or args.updates < 1:
        parser.error("--rounds and --updates must be >= 1")
    torch.set_num_threads(1)
    learner = make_learner(0)
    rng = np.random.default_rng(1)
    times: dict[str, list[float]] = {}
    for round_ in range(args.rounds):
        for batch in MIX:
            for fused in (True, False):
                key = f"{'fused' if fused else 'autograd'} b{batch}"
                times.setdefault(key, []).append(time_updates(learner, batch, fused, args.updates, rng))
        for policy_only in (False, True):
            times.setdefault("copy policy" if policy_only else "copy all", []).append(
                time_copies(learner.network, policy_only, max(5, args.updates // 5))
            )
        print(f"round {round_ + 1}/{args.rounds}: " + ", ".join(f"{k} {v[-1]:.2f}" for k, v in times.items()), file=sys.stderr)
    median = {key: statistics.median(values) for key, values in times.items()}
    weight = sum(MIX.values())
    mixed = {kind: sum(n * median[f"{kind} b{batch}"] for batch, n in MIX.items()) / weight for kind in ("fused", "autograd")}
    ratio = mixed["fused"] / mixed["autograd"]
    text = (
        ", ".join(f"{key} {value:.2f} ms" for key, value in median.items())
        + f"; at the pendulum's mix ({', '.join(f'{n} at batch {b}' for b, n in MIX.items())} per step): "
        f"fused {mixed['fused']:.2f} ms, autograd {mixed['autograd']:.2f} ms per update, ratio {ratio:.2f}"
        f" (median of {args.rounds} rounds of {args.updates} updates)"
    )
    print(text)
    if not args.no_record:
        from record import append_row, machine

        append_row(
            "Policy update and snapshot cost (`benchmarks/policy_update.py`)",
            ["date", "command", "machine", "figures"],
            [
                f"{datetime.now(UTC):%Y-%m-%d}",
                "`python benchmarks/policy_update.py " + " ".join(sys.argv[1:]) + "`",
                f"{machine()}, torch {torch.__version__}, 1 torch thread",
                text,
            ],
        )


if __name__ == "__main__":
    main()
