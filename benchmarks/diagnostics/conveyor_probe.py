"""Can the Full features remember an orange that has left the camera? A diagnostic for issue 14.

    python benchmarks/diagnostics/conveyor_probe.py [--taus 10 40] [--iterations 0 1000 3000] [--train-episodes 6] [--lstm-units 150]

On the orange selector the agent's camera shows the belt upstream of the arm; an orange leaves the
window 30 steps before it crosses the working line, where the end effector must be. The x the
teacher steers towards (the next orange to cross) is therefore almost never in the current frame,
and a policy can only find it in the LSTM's memory. This asks whether the world model's features
hold it, and how that depends on tau, the sequence length the world model trains on and the
history a stored correction keeps:

1. Run --train-episodes + --test-episodes episodes of the first stage (oranges only, the end
   effector low), the end effector driven by slow random motion (an Ornstein-Uhlenbeck process,
   independent of the oranges, so that the executed actions say nothing about the target), and keep
   every 64x64 camera frame, the executed action and the oracle's x target.
2. For each tau in --taus, train a Full world model (the settings `studio simulate` uses, that tau)
   on the training episodes; after each of --iterations read the features on every step in two
   ways: the actor's LSTM state from the episode start (``episode``), and the state recomputed over
   the last tau steps (``window``: what a stored correction's replay sees). M-less reads the frame
   alone.
3. Fit read-outs from each representation to the oracle's x target on the training episodes and
   report R2 on the test episodes: a ridge regression (penalty picked on the last training
   episode), on all steps and on the steps where the next orange has left the window, and a small
   MLP like the policy head (the x of a blob is not a linear function of pixels or features).
   Two references without learning: the current frame alone, and the frames 28-36 steps back,
   where the next orange was last in view (what a perfect memory would give).

A higher R2 means the policy head can find the orange's x there.
Appends one row per (representation, iterations) to benchmarks/results/records.md unless --no-record.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from datetime import date
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

from feature_probe import features, ridge_r2  # noqa: E402
from record import append_row  # noqa: E402

EPISODE_STEPS = 600
EPISODE_SEED_BASE = 7_000  # away from simulate's training (seed-based) and evaluation (1e6+) episodes
SECTION = "The orange selector's memory (`benchmarks/diagnostics/conveyor_probe.py`)"


def drive(seed: int, steps: int) -> dict:
    """One first-stage episode with the end effector wandering at random, low on the belt."""
    from studio.envs import conveyor, make_env
    from studio.teachers.oracles import conveyor_oracle

    env = make_env("conveyor", episode_steps=steps, options={"pears": False})
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=EPISODE_SEED_BASE + seed)
    frames, executed, targets, hidden = [obs], [], [], []
    wander = 0.0
    for _ in range(steps):
        belt = env.unwrapped
        targets.append(conveyor_oracle(belt)[0])
        nxt = next(((x, y) for kind, x, y in belt.upcoming() if kind == conveyor.ORANGE), None)
        hidden.append(nxt is not None and nxt[1] >= conveyor.CAMERA_ROWS)  # the next orange has left the window
        wander = float(np.clip(0.9 * wander + rng.normal(0.0, 0.25), -1.0, 1.0))
        action = np.array([wander, -1.0], np.float32)
        executed.append(action)
        obs, _, terminated, truncated, _ = env.step(action)
        frames.append(obs)
        if terminated or truncated:
            break
    env.close()
    n = len(executed)
    return {
        "frames": np.array(frames[: n + 1], np.float32),
        "actions": np.array(executed, np.float32),
        "targets": np.array(targets, np.float64)[:, None],
        "hidden": np.array(hidden, bool),
    }


def mlp_r2(train_x, train_y, test_x, test_y, seed: int, epochs: int = 60) -> np.ndarray:
    """Test R2 of a small MLP read-out (LayerNorm, 256 ReLU, linear), the policy head's shape at a
    quarter of its width, fitted by Adam on the training steps."""
    torch.manual_seed(seed)
    x, y = torch.as_tensor(train_x, dtype=torch.float32), torch.as_tensor(train_y, dtype=torch.float32)
    head = torch.nn.Sequential(
        torch.nn.LayerNorm(x.shape[1]), torch.nn.Linear(x.shape[1], 256), torch.nn.ReLU(), torch.nn.Linear(256, y.shape[1])
    )
    optimizer = torch.optim.Adam(head.parameters(), lr=1e-3, weight_decay=1e-4)
    order = np.random.default_rng(seed)
    for _ in range(epochs):
        for rows in np.array_split(order.permutation(len(x)), max(1, len(x) // 64)):
            optimizer.zero_grad()
            torch.nn.functional.mse_loss(head(x[rows]), y[rows]).backward()
            optimizer.step()
    with torch.no_grad():
        predicted = head(torch.as_tensor(test_x, dtype=torch.float32)).numpy()
    return 1.0 - ((predicted - test_y) ** 2).mean(0) / np.maximum(test_y.var(0), 1e-12)


def r2_both(x: dict, fit, valid, test, seed: int = 0) -> tuple[float, float, float]:
    """Test R2 of a ridge read-out on all steps and on the steps where the next orange is out of the
    camera's view, and of an MLP read-out on all steps."""
    stack = lambda eps: np.concatenate([x[id(e)] for e in eps])
    target = lambda eps: np.concatenate([e["targets"] for e in eps])
    r2 = float(ridge_r2(stack(fit), target(fit), x[id(valid)], valid["targets"], stack(test), target(test))[0])
    mask = np.concatenate([e["hidden"] for e in test])
    hidden = float(
        ridge_r2(
            stack(fit), target(fit), x[id(valid)][valid["hidden"]], valid["targets"][valid["hidden"]], stack(test)[mask], target(test)[mask]
        )[0]
    )
    mlp = float(mlp_r2(stack(fit + [valid]), target(fit + [valid]), stack(test), target(test), seed)[0])
    return r2, hidden, mlp


def past_frames(episode: dict, lags: tuple[int, ...]) -> np.ndarray:
    """A perfect memory's reference: the frames ``lags`` steps back (zeros before the start), 16x16."""
    small = episode["frames"][:-1].reshape(-1, 16, 4, 16, 4).mean(axis=(2, 4)).reshape(-1, 256)
    out = [np.concatenate([np.zeros((lag, 256), np.float32), small[: len(small) - lag]]) for lag in lags]
    return np.concatenate(out, axis=1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--taus", type=int, nargs="+", default=[10, 40], help="sequence lengths of the Full world models")
    parser.add_argument(
        "--recall", type=int, nargs="+", default=[0], help="--recall-steps of the Full world models (each with each tau above it)"
    )
    parser.add_argument("--iterations", type=int, nargs="+", default=[0, 1000, 3000], help="world-model iterations at which to probe")
    parser.add_argument("--train-episodes", type=int, default=6)
    parser.add_argument("--test-episodes", type=int, default=2)
    parser.add_argument("--recall-weight", type=float, default=1.0, help="the recall term's weight")
    parser.add_argument("--lstm-units", type=int, default=150, help="the LSTM's size (the paper's: 150)")
    parser.add_argument("--wm-lr", type=float, default=None, help="the world model's Adam learning rate (None: studio's)")
    parser.add_argument("--wm-batch", type=int, default=None, help="sequences per iteration (None: studio's)")
    parser.add_argument("--wm-targets", type=int, default=None, help="predictions per sequence (None: studio's)")
    parser.add_argument(
        "--precision",
        default="fp32",
        choices=("fp32", "bf16", "auto"),
        help="the world model's arithmetic (fp32 by default, so that rows from different CPUs compare)",
    )
    parser.add_argument("--steps", type=int, default=EPISODE_STEPS, help="steps per episode")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-mless", action="store_true", help="skip the M-less representation")
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args(argv)
    if (
        args.train_episodes < 2
        or args.test_episodes < 1
        or sorted(args.iterations) != args.iterations
        or min(args.iterations) < 0
        or min(args.taus) < 1
        or args.steps <= max(args.taus)
    ):
        parser.error(
            "need --train-episodes >= 2, --test-episodes >= 1, increasing --iterations >= 0, --taus >= 1 and --steps longer than every tau"
        )
    torch.set_num_threads(1)

    from studio.core.config import ModelConfig, WorldModelConfig, override
    from studio.learners import WorldModelTrainer
    from studio.model import Network

    started = time.time()
    total = args.train_episodes + args.test_episodes
    episodes = []
    for k in range(total):
        episodes.append(drive(k, args.steps))
    train, test = episodes[: args.train_episodes], episodes[args.train_episodes :]
    fit, valid = train[:-1], train[-1]
    hidden_share = float(np.mean(np.concatenate([e["hidden"] for e in test])))
    print(f"drove {total} episodes; on the test episodes the next orange is out of view on {hidden_share:.0%} of the steps", flush=True)
    rows = []
    references = [("the frame alone, 16x16", (0,)), ("the frames 28-36 steps back, 16x16", (28, 30, 32, 34, 36))]
    for name, lags in references:
        r2, hidden, mlp = r2_both({id(e): past_frames(e, lags) for e in episodes}, fit, valid, test, args.seed)
        rows.append((name, "-", "-", r2, hidden, mlp))
        print(f"{name:24s} R2 ridge {r2:+.2f} (out of view {hidden:+.2f}), MLP {mlp:+.2f}", flush=True)
    models = [("mless", 10, 0)] * (not args.no_mless) + [("full", tau, k) for tau in args.taus for k in args.recall if k < tau]
    for arch, tau, recall in models:
        torch.manual_seed(args.seed)
        network = Network(ModelConfig(arch=arch, recall_steps=recall, lstm_units=args.lstm_units, precision=args.precision), action_dim=2)
        config = override(
            WorldModelConfig(sequence_length=tau, recall_weight=args.recall_weight),
            learning_rate=args.wm_lr,
            batch_sequences=args.wm_batch,
            targets_per_sequence=args.wm_targets,
        )
        trainer = WorldModelTrainer(network=network, config=config, rng=np.random.default_rng(args.seed))
        for episode in train:
            trainer.buffer.start_episode(episode["frames"][0])
            for action, frame in zip(episode["actions"], episode["frames"][1:]):
                trainer.buffer.add(action, frame)
        done, clock = 0, time.process_time()
        for iterations in args.iterations:
            while done < iterations:
                chunk = min(100, iterations - done)
                trainer.train(chunk)
                done += chunk
            seconds = time.process_time() - clock
            for memory in ("episode", "window") if arch == "full" else ("episode",):
                x = {id(e): features(network, e, memory, window=tau) for e in episodes}
                r2, hidden, mlp = r2_both(x, fit, valid, test, args.seed)
                units = f", LSTM {args.lstm_units}" * (args.lstm_units != 150) + "".join(
                    f", {flag} {value:g}"
                    for flag, value in (("lr", args.wm_lr), ("batch", args.wm_batch), ("targets", args.wm_targets))
                    if value is not None
                )
                name = (
                    "M-less"
                    if arch == "mless"
                    else f"Full, tau {tau}{f', recall {recall} x{args.recall_weight:g}' * bool(recall)}{units} ({memory})"
                )
                rows.append((name, str(iterations), f"{seconds:.0f}", r2, hidden, mlp))
                print(
                    f"{name:24s} iterations {iterations:5d} ({seconds:4.0f} s)  R2 ridge {r2:+.2f} "
                    f"(out of view {hidden:+.2f}), MLP {mlp:+.2f}",
                    flush=True,
                )
    minutes = (time.time() - started) / 60
    print(f"wall {minutes:.1f} min")
    if not args.no_record:
        command = "python benchmarks/diagnostics/conveyor_probe.py " + " ".join(argv if argv is not None else sys.argv[1:])
        machine = f"{platform.machine()}, {torch.get_num_threads()} torch thread"
        for name, iterations, seconds, r2, hidden, mlp in rows:
            append_row(
                SECTION,
                [
                    "date",
                    "command",
                    "machine",
                    "features",
                    "world-model iterations",
                    "CPU s",
                    "test R2 of the target x, ridge",
                    "ridge, the orange out of view",
                    "MLP read-out",
                ],
                [str(date.today()), f"`{command.strip()}`", machine, name, iterations, seconds, f"{r2:.2f}", f"{hidden:.2f}", f"{mlp:.2f}"],
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
