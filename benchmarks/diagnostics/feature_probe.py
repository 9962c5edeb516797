"""What do the Full and M-less features know about the occluded car? A diagnostic for issue 3.

    python benchmarks/diagnostics/feature_probe.py [--iterations 0 300 900 2700] [--train-tracks 4] [--test-tracks 2] [--wm-target frame]

On occluded Car Racing, M-less SRL learned better policies than Full in every method
(docs/history/car-racing.md). This asks whether the representation is the cause:

1. Drive --train-tracks + --test-tracks tracks with the oracle, its steering perturbed by slow
   noise so the car wanders off the centre line, and keep every occluded 64x64 frame, the executed
   action, the oracle's clean action (the label a simulated teacher teaches towards) and what the
   frame hides: the car's signed distance from the centre line, its speed and its yaw rate.
2. Train a Full, a Full without actions into its LSTM (--lstm-actions off) and an M-less world model on the training tracks (the settings `studio simulate`
   uses), and after each of --iterations read the features the policy would see on every step:
   Full with the actor's episode-long LSTM state and with the 10-step window replay uses, M-less
   FC3 of the frame alone.
   As a fourth reader, the last executed action alone.
3. Measure the world model's loss on the test tracks beside two baselines that learn nothing:
   copying the current frame as the prediction of the next (Full), and predicting every pixel's
   mean (M-less). A Full loss above the copy baseline has learned no dynamics.
4. Fit ridge regressions from the features to each target on the training tracks and report R2 on
   the test tracks (the ridge penalty picked on the last training track).

A higher R2 means a linear read-out, the first layer of the policy head, finds the target there.
Appends one row per (arch, iterations) to benchmarks/results/records.md unless --no-record.
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from datetime import date
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

from record import append_row  # noqa: E402

ARCHS = ("full", "full-noactions", "mless")
TARGETS = ("steer label", "gas label", "brake label", "offset", "speed", "yaw rate")
PENALTIES = (0.1, 1.0, 10.0, 100.0, 1000.0)
EPISODE_STEPS = 1000
TRACK_SEED_BASE = 5_000  # away from simulate's training (seed-based) and evaluation (1e6+) tracks


def drive(seed: int, steps: int) -> dict:
    """One track driven by the oracle with slowly drifting steering noise."""
    from studio.envs import make_env
    from studio.teachers.oracles import _track_plan, carracing_oracle

    env = make_env("carracing", episode_steps=steps)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=TRACK_SEED_BASE + seed)
    frames, executed, labels, hidden = [obs], [], [], []
    drift = 0.0
    for _ in range(steps):
        label = env.normalize_action(carracing_oracle(env.env))
        drift = 0.95 * drift + rng.normal(0.0, 0.12)  # an Ornstein-Uhlenbeck steering error, std ~0.4
        action = label.copy()
        action[0] = np.clip(action[0] + drift, -1.0, 1.0)
        state = info["state"]
        plan = _track_plan(env.unwrapped.track)
        nearest = int(np.argmin(((plan.centre - state[:2]) ** 2).sum(axis=1)))
        along = plan.centre[(nearest + 1) % len(plan.centre)] - plan.centre[nearest]
        off = state[:2] - plan.centre[nearest]
        offset = (along[0] * off[1] - along[1] * off[0]) / max(math.hypot(*along), 1e-9)  # + = left of the line
        hidden.append([offset, math.hypot(state[3], state[4]), state[5]])
        labels.append(label)
        executed.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        frames.append(obs)
        if terminated or truncated:
            break
    env.close()
    n = len(executed)
    return {
        "frames": np.array(frames[: n + 1], np.float32),
        "actions": np.array(executed, np.float32),
        "targets": np.concatenate([np.array(labels, np.float64), np.array(hidden, np.float64)], axis=1),
    }


@torch.no_grad()
def held_out_loss(network, episodes: list[dict], length: int = 10) -> float:
    """The world-model loss (last step of each window, as trained) over every window of the episodes."""
    losses = []
    for e in episodes:
        frames, actions = torch.from_numpy(e["frames"]), torch.from_numpy(e["actions"])
        starts = range(0, len(actions) - length + 1, 5)
        windows = torch.stack([frames[k : k + length + 1] for k in starts])
        acts = torch.stack([actions[k : k + length] for k in starts])
        losses.append(float(network.world_model_loss(windows, acts, "last")))
    return float(np.mean(losses))


def baselines(episodes: list[dict]) -> dict:
    """Losses of predictors that learn nothing: copy the current frame; every pixel's mean."""
    copy = np.mean([((e["frames"][1:] - e["frames"][:-1]) ** 2).mean() for e in episodes])
    stacked = np.concatenate([e["frames"] for e in episodes])
    return {"full": float(copy), "mless": float(((stacked - stacked.mean(0)) ** 2).mean())}


@torch.no_grad()
def features(network, episode: dict, memory: str, window: int = 10) -> np.ndarray:
    """The state representation s_t the policy reads at every step of one episode."""
    from studio.model import Actor

    actor = Actor(network, memory=memory, window=window)
    out = []
    for t, action in enumerate(episode["actions"]):
        actor.act(episode["frames"][t])
        out.append(network.represent(actor._z, actor.state.h)[0].numpy())
        actor.commit(action)
    return np.array(out)


def ridge_r2(train_x, train_y, valid_x, valid_y, test_x, test_y) -> np.ndarray:
    """Test R2 per target of a ridge fit whose penalty is chosen on the validation split."""
    mean_x, mean_y = train_x.mean(0), train_y.mean(0)
    xt, yt = train_x - mean_x, train_y - mean_y
    gram, cross = xt.T @ xt, xt.T @ yt
    best, best_error = None, None
    for penalty in PENALTIES:
        weights = np.linalg.solve(gram + penalty * len(xt) * np.eye(len(gram)) / 100, cross)
        error = (((valid_x - mean_x) @ weights + mean_y - valid_y) ** 2).mean(0)
        best = weights if best is None else np.where(error < best_error, weights, best)
        best_error = error if best_error is None else np.minimum(error, best_error)
    predicted = (test_x - mean_x) @ best + mean_y
    variance = test_y.var(0)
    r2 = 1.0 - ((predicted - test_y) ** 2).mean(0) / np.maximum(variance, 1e-12)
    return np.where(variance > 1e-8, r2, np.nan)  # a target constant on the test tracks: no R2


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--iterations",
        type=int,
        nargs="+",
        default=[0, 300, 900, 2700],
        help="world-model iterations at which to probe (a 6000-step run at 0.15 per step gets 900)",
    )
    parser.add_argument("--train-tracks", type=int, default=4)
    parser.add_argument("--test-tracks", type=int, default=2)
    parser.add_argument("--steps", type=int, default=EPISODE_STEPS, help="steps per track")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--archs",
        nargs="+",
        default=list(ARCHS),
        choices=ARCHS,
        help="full-noactions: Full with zeros in place of the executed actions (--lstm-actions off)",
    )
    parser.add_argument(
        "--memories",
        nargs="+",
        default=["episode"],
        choices=("episode", "window"),
        help="the Full actor's LSTM state: from the episode start, and/or over the last 10 steps",
    )
    parser.add_argument("--wm-target", default="frame", help="what the Full world models' decoder predicts (studio's --wm-target)")
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args(argv)
    if args.train_tracks < 2 or args.test_tracks < 1 or sorted(args.iterations) != args.iterations or min(args.iterations) < 0:
        parser.error("need --train-tracks >= 2, --test-tracks >= 1 and increasing --iterations >= 0")
    torch.set_num_threads(1)

    from studio.core.config import ModelConfig, WorldModelConfig
    from studio.learners import WorldModelTrainer
    from studio.model import Network

    started = time.time()
    tracks = args.train_tracks + args.test_tracks
    episodes = []
    for k in range(tracks):
        episodes.append(drive(k, args.steps))
        print(f"drove track {k + 1}/{tracks}: {len(episodes[-1]['actions'])} steps", flush=True)
    train, test = episodes[: args.train_tracks], episodes[args.train_tracks :]
    fit, valid = train[:-1], train[-1]
    floor = baselines(test)
    print(f"baselines on the test tracks: copy the current frame {floor['full']:.5f}, every pixel's mean {floor['mless']:.5f}", flush=True)
    targets = lambda eps: np.concatenate([e["targets"] for e in eps])
    previous = {id(e): np.concatenate([np.zeros((1, 3)), e["actions"][:-1]]) for e in episodes}
    stack = lambda x, eps: np.concatenate([x[id(e)] for e in eps])
    r2 = ridge_r2(stack(previous, fit), targets(fit), previous[id(valid)], valid["targets"], stack(previous, test), targets(test))
    rows = [("last executed action", 0, "-", "-", r2)]
    print(f"{'last action':16s} R2 " + "  ".join(f"{t} {v:+.2f}" for t, v in zip(TARGETS, r2)), flush=True)
    for arch in args.archs:
        torch.manual_seed(args.seed)
        model = (
            ModelConfig(arch="full", lstm_actions=False, wm_target=args.wm_target)
            if arch == "full-noactions"
            else ModelConfig(arch=arch, wm_target=args.wm_target)
        )
        network = Network(model, action_dim=3)
        config = WorldModelConfig()
        trainer = WorldModelTrainer(network=network, config=config, rng=np.random.default_rng(args.seed))
        for episode in train:
            trainer.buffer.start_episode(episode["frames"][0])
            for action, frame in zip(episode["actions"], episode["frames"][1:]):
                trainer.buffer.add(action, frame)
        done = 0
        for iterations in args.iterations:
            while done < iterations:
                chunk = min(100, iterations - done)
                trainer.train(chunk)
                done += chunk
            loss = f"{held_out_loss(network, test):.5f}"
            baseline = floor["mless" if arch == "mless" else "full"]
            for memory in args.memories if arch != "mless" else ("episode",):
                x = {id(e): features(network, e, memory) for e in episodes}
                r2 = ridge_r2(stack(x, fit), targets(fit), x[id(valid)], valid["targets"], stack(x, test), targets(test))
                target = f", {args.wm_target} target" * (args.wm_target != "frame")
                name = arch if arch == "mless" else f"{arch}{target} ({memory})"
                rows.append((name, iterations, loss, f"{baseline:.5f}", r2))
                print(
                    f"{name:16s} iterations {iterations:5d}  test loss {loss} (baseline {baseline:.5f})  R2 "
                    + "  ".join(f"{t} {v:+.2f}" for t, v in zip(TARGETS, r2)),
                    flush=True,
                )
    minutes = (time.time() - started) / 60
    print(f"wall {minutes:.1f} min")
    if not args.no_record:
        command = "python benchmarks/diagnostics/feature_probe.py " + " ".join(argv if argv is not None else sys.argv[1:])
        machine = f"{platform.machine()}, {torch.get_num_threads()} torch thread"
        for name, iterations, loss, baseline, r2 in rows:
            append_row(
                "Car racing feature probe (`benchmarks/diagnostics/feature_probe.py`)",
                [
                    "date",
                    "command",
                    "machine",
                    "features",
                    "world-model iterations",
                    "test loss",
                    "baseline loss (copy / mean)",
                    *[f"test R2 {t}" for t in TARGETS],
                ],
                [str(date.today()), f"`{command.strip()}`", machine, name, str(iterations), loss, baseline, *[f"{v:.2f}" for v in r2]],
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
