"""World-model iteration speed and learning per CPU-second, today's path beside the previous one.

    python benchmarks/wm_throughput.py [--seconds 20] [--rounds 3] [--learn-iterations 300] [--no-record]

Each variant runs in its own process (one torch thread, nothing else of studio's running), on the
same frames of one task (--env; pendulum by default), gathered with smooth random actions:

    previous  the code before this benchmark's change: float32, the LSTMCell stepped in a Python
              loop, Adam's per-tensor loop, glibc's default allocator settings
    fp32      today's float32 path: one fused LSTM call, fused Adam, freed memory kept for reuse
    bf16      the same under bfloat16 autocast (where the CPU has native bfloat16)
    *-all     the loss on every step of each sequence (10x the supervised frames)
    *-encK    the encoder's gradient from the last K frames of each sequence only
              (--wm-encoder-grad-steps K); the earlier frames encoded without one
    *-tK      20/K sequences of 10+K-1 steps, each predicting its last K frames (--wm-batch 20/K
              --wm-targets K): as many predictions as 20 x 1, each with at least 10 steps of
              history, from fewer encoded frames. bf16-enc2-t2 is the default.

Speed: ms per iteration (20 predictions: 20 sequences x 10 steps, or 10 x 11 with -t2), sequences and
supervised frames per second;
the median of --rounds measurements, taken in turn across the variants.
Learning: --learn-iterations iterations from the same initial weights and the same sampled
sequences, then the next-frame loss on a held-out episode beside copying the current frame; the
learning figure per CPU-second is the loss drop per second of training. Appends a row to
benchmarks/results/records.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

os.environ.setdefault("XDG_RUNTIME_DIR", "/tmp")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

VARIANTS = (
    "previous",
    "fp32",
    "bf16",
    "fp32-all",
    "bf16-all",
    "fp32-enc1",
    "fp32-enc2",
    "fp32-enc3",
    "bf16-enc1",
    "bf16-enc2",
    "fp32-enc2-t2",
    "bf16-enc2-t2",
    "bf16-enc3-t2",
    "bf16-enc3-t3",
)


def design(variant: str) -> tuple[int, int, int]:
    """(sequences, steps per sequence, predictions per sequence) of one variant's iteration."""
    targets = int(variant.split("-t")[1]) if "-t" in variant else 1
    return 20 // targets, 10 + targets - 1, targets


def collect(env_name: str, steps: int, seed: int):
    """Frames and actions of episodes with random actions, as the world model's buffer holds them."""
    from studio.envs import make_env
    from studio.learners.buffers import SequenceBuffer

    env = make_env(env_name)
    rng = np.random.default_rng(seed)
    buffer = SequenceBuffer(steps + 10, env.action_dim, rng=np.random.default_rng(seed))
    obs, _ = env.reset(seed=seed)
    buffer.start_episode(obs)
    action = np.zeros(env.action_dim, np.float32)
    for _ in range(steps):
        action = np.clip(action + rng.normal(0, 0.5, env.action_dim), -1, 1).astype(np.float32)  # smooth, so the motion varies
        obs, _, terminated, truncated, _ = env.step(action)
        buffer.add(action, obs)
        if terminated or truncated:
            obs, _ = env.reset()
            buffer.start_episode(obs)
    env.close()
    return buffer


def previous_loss(network, frames: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """The world-model loss as the code computed it before the fused LSTM: cell steps in a loop."""
    batch, steps = frames.shape[0], frames.shape[1] - 1
    z = network.encoder(frames[:, :-1].reshape(batch * steps, *frames.shape[2:])).view(batch, steps, -1)
    inputs = torch.cat([network.fc_action(actions), network.fc_obs(z)], dim=2)
    state = network.initial_state(batch)
    for t in range(steps):
        state = network.lstm(inputs[:, t], state)
    s = network.represent(z[:, -1], state[0])
    return torch.mean((network.decoder(s) - frames[:, -1]) ** 2)


def held_out_losses(network, buffer) -> tuple[float, float]:
    """Next-frame MSE of the model (last step of every window) and of copying the current frame."""
    starts = np.arange(0, len(buffer) - 11, 3)
    idx = starts[:, None] + np.arange(11)[None, :]
    same = np.all(buffer.episode[idx] == buffer.episode[idx[:, :1]], axis=1) & np.all(buffer.has_action[idx[:, :-1]], axis=1)
    idx = idx[same]
    frames = torch.from_numpy(buffer.frames[idx].astype(np.float32) / 255.0)
    actions = torch.from_numpy(buffer.actions[idx[:, :-1]])
    with torch.no_grad():
        model = float(network.world_model_loss(frames, actions, "last"))
    copy = float(torch.mean((frames[:, -1] - frames[:, -2]) ** 2))
    return model, copy


def run_variant(variant: str, seconds: float, learn_iterations: int, env: str, part: str, lr: float = 5e-4) -> dict:
    """One part of one variant, in this process (the parent starts a process per variant and part):
    its speed (``part`` 'speed': ms per iteration) or its learning ('learn')."""
    from studio.core.config import ModelConfig
    from studio.core.threads import keep_freed_memory
    from studio.model import Network

    torch.set_num_threads(1)
    if variant != "previous":
        keep_freed_memory()
    precision = "bf16" if variant.startswith("bf16") else "fp32"
    loss_steps = "all" if variant.endswith("-all") else "last"
    encoder_grad_steps = int(variant.split("-enc")[1].split("-")[0]) if "-enc" in variant else 0
    sequences, length, targets = design(variant)
    train_buffer, test_buffer = collect(env, 2000, 0), collect(env, 800, 1)

    def make():
        torch.manual_seed(0)
        network = Network(ModelConfig(precision=precision), train_buffer.actions.shape[1])
        fused = variant != "previous"
        return network, torch.optim.Adam(network.world_model_parameters(), lr=lr, fused=fused)

    def iteration(network, optimizer, batch) -> float:
        if variant == "previous":
            loss = previous_loss(network, batch.frames, batch.actions)
        else:
            with network.training_precision():
                loss = network.world_model_loss(batch.frames, batch.actions, loss_steps, encoder_grad_steps, targets=targets)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        return loss.item()

    if part == "speed":
        network, optimizer = make()
        batches = [train_buffer.sample(sequences, length) for _ in range(16)]
        for batch in batches[:3]:
            iteration(network, optimizer, batch)
        count, started = 0, time.process_time()
        while time.process_time() - started < seconds:
            iteration(network, optimizer, batches[count % len(batches)])
            count += 1
        return {"variant": variant, "ms_per_iteration": (time.process_time() - started) / count * 1000.0}

    network, optimizer = make()
    train_buffer.rng = np.random.default_rng(7)  # every variant trains on the same sequences
    start_loss, copy_loss = held_out_losses(network, test_buffer)
    started = time.process_time()
    for _ in range(learn_iterations):
        iteration(network, optimizer, train_buffer.sample(sequences, length))
    learn_seconds = time.process_time() - started
    end_loss, _ = held_out_losses(network, test_buffer)
    return {
        "variant": variant,
        "held_out_loss_start": start_loss,
        "held_out_loss": end_loss,
        "copy_loss": copy_loss,
        "learn_seconds": learn_seconds,
        "loss_drop_per_cpu_second": (start_loss - end_loss) / learn_seconds,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="CPU seconds of each speed measurement per variant")
    parser.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="speed measurements per variant, taken in turn (variant A, B, ..., A, B, ...); the median is reported, "
        "so that a slow spell of a shared machine does not fall on one variant only",
    )
    parser.add_argument("--learn-iterations", type=int, default=300, help="iterations of the learning comparison per variant")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--wm-lr", type=float, default=5e-4, help="the world model's Adam learning rate in every variant")
    parser.add_argument("--env", default="pendulum", help="the task whose frames (random smooth actions) train the model")
    parser.add_argument("--no-record", action="store_true", help="do not append a row to benchmarks/results/records.md")
    parser.add_argument("--variant", default=None, help=argparse.SUPPRESS)  # internal: run one variant here
    parser.add_argument("--part", default="speed", choices=("speed", "learn"), help=argparse.SUPPRESS)  # internal
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    if args.variant is not None:
        print(json.dumps(run_variant(args.variant, args.seconds, args.learn_iterations, args.env, args.part, args.wm_lr)))
        return

    def child(variant: str, part: str) -> dict:
        out = subprocess.run(
            [
                sys.executable,
                __file__,
                "--variant",
                variant,
                "--part",
                part,
                "--seconds",
                str(args.seconds),
                "--learn-iterations",
                str(args.learn_iterations),
                "--env",
                args.env,
                "--wm-lr",
                str(args.wm_lr),
            ],
            capture_output=True,
            text=True,
            check=True,
        )
        result = json.loads(out.stdout.strip().splitlines()[-1])
        print(result, file=sys.stderr)
        return result

    speeds = {variant: [] for variant in args.variants}
    for _ in range(args.rounds):
        for variant in args.variants:
            speeds[variant].append(child(variant, "speed")["ms_per_iteration"])
    results = []
    for variant in args.variants:
        result = child(variant, "learn")
        ms = float(np.median(speeds[variant]))
        sequences, _, targets = design(variant)
        supervised = 20 * 10 if variant.endswith("-all") else sequences * targets
        result.update(
            ms_per_iteration=ms,
            ms_per_iteration_rounds=speeds[variant],
            sequences_per_second=sequences * 1000.0 / ms,
            supervised_frames_per_second=supervised * 1000.0 / ms,
        )
        results.append(result)
    base = next((r for r in results if r["variant"] == "previous"), results[0])
    for r in results:
        r["speedup"] = base["ms_per_iteration"] / r["ms_per_iteration"]
    figures = f"{args.env}, world-model lr {args.wm_lr:g}: " + "; ".join(
        f"{r['variant']}: {r['ms_per_iteration']:.1f} ms/it ({r['speedup']:.2f}x; rounds "
        f"{'/'.join(f'{ms:.1f}' for ms in r['ms_per_iteration_rounds'])}), {r['sequences_per_second']:.0f} seq/s, "
        f"{r['supervised_frames_per_second']:.0f} supervised frames/s; held-out loss after {args.learn_iterations} it "
        f"{r['held_out_loss']:.5f} (start {r['held_out_loss_start']:.4f}, copy {r['copy_loss']:.5f}) in {r['learn_seconds']:.1f} CPU s"
        for r in results
    )
    print(json.dumps(results, indent=1))
    print(figures)
    if not args.no_record:
        from record import append_row, machine

        command = "python benchmarks/wm_throughput.py " + " ".join(sys.argv[1:])
        append_row(
            "World-model iteration speed (`benchmarks/wm_throughput.py`)",
            ["date", "command", "machine", "figures"],
            [
                f"{datetime.now(UTC):%Y-%m-%d}",
                f"`{command.strip()}`",
                f"{machine()}, torch {torch.__version__}, 1 torch thread, native bf16: {torch.cpu._is_avx512_bf16_supported()}",
                figures,
            ],
        )


if __name__ == "__main__":
    main()
