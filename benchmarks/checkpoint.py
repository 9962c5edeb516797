"""How long a learner checkpoint stalls the other threads (the 20 Hz control loop among them).

    python benchmarks/checkpoint.py [--frames 12000] [--corrections 2000] [--no-record]

Fills a serve learner's buffers as a 10-minute pendulum session would (12000 world-model frames,
2000 D-COACH corrections with their 11-frame histories), then writes its checkpoint twice while a
ticker thread sleeps 1 ms at a time and records how late it wakes: once with studio's checkpoint
(studio.model.files: large arrays written raw, in pieces, outside the pickle) and once with
a plain ``torch.save`` of the same state, the way the first version did it. Reports the write
time, the size, and the ticker's worst and p99 delay for each; appends a row to benchmarks/results/records.md.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import tempfile
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch
from record import append_row

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from studio.core.config import serve_config  # noqa: E402
from studio.model import Network  # noqa: E402
from studio.model.files import CHECKPOINT_VERSION  # noqa: E402
from studio.runtime.learner_thread import LearnerThread  # noqa: E402

SECTION = "Checkpoint stalls (`benchmarks/checkpoint.py`)"
HEADER = [
    "date",
    "command",
    "machine",
    "studio checkpoint: write s / MB / worst stall ms / p99 ms",
    "torch.save: write s / MB / worst stall ms / p99 ms",
]


def _stalls(write) -> tuple[float, float, float]:
    gaps, done = [], threading.Event()

    def tick():
        last = time.perf_counter()
        while not done.is_set():
            time.sleep(0.001)
            now = time.perf_counter()
            gaps.append(now - last)
            last = now

    ticker = threading.Thread(target=tick)
    ticker.start()
    time.sleep(0.2)
    started = time.perf_counter()
    write()
    seconds = time.perf_counter() - started
    done.set()
    ticker.join()
    return seconds, 1000 * max(gaps), 1000 * float(np.percentile(gaps, 99))


def _size(path: Path) -> float:
    return int(subprocess.check_output(["du", "-sb", str(path)]).split()[0]) / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=12000)
    parser.add_argument("--corrections", type=int, default=2000)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = serve_config()
    learner = LearnerThread(
        network=Network(config.model, 1),
        method="dcoach",
        world_model=config.world_model,
        dcoach=config.dcoach,
        imitation=config.imitation,
        seed=0,
    )
    rng = np.random.default_rng(0)
    buffer = learner.trainer.buffer
    buffer.start_episode(rng.random((64, 64)))
    for _ in range(args.frames):
        buffer.add(np.array([0.1], np.float32), rng.random((64, 64)))
    for _ in range(args.corrections):
        learner.learner.buffer.add(
            rng.integers(0, 255, (11, 64, 64), dtype=np.uint8),
            np.zeros((10, 1), np.float32),
            np.ones(10, np.float32),
            np.zeros(1, np.float32),
        )
    with tempfile.TemporaryDirectory() as tmp:
        ours = Path(tmp) / "checkpoints"
        plain = Path(tmp) / "plain.pt"
        state = {"version": CHECKPOINT_VERSION, "network": learner.network, "trainer": learner.trainer, "learner": learner.learner}
        ours_figures = _stalls(lambda: learner._prepare().write(ours))
        plain_figures = _stalls(lambda: torch.save(state, plain))
        cells = [
            f"{s:.2f} / {_size(p):.0f} / {worst:.0f} / {p99:.1f}" for (s, worst, p99), p in ((ours_figures, ours), (plain_figures, plain))
        ]
    print(f"studio checkpoint: {cells[0]}\ntorch.save:        {cells[1]}")
    if not args.no_record:
        append_row(
            SECTION,
            HEADER,
            [
                datetime.now(UTC).strftime("%Y-%m-%d"),
                "`python benchmarks/checkpoint.py " + " ".join(sys.argv[1:]) + "`",
                f"{platform.machine()}, 2 cores",
                *cells,
            ],
        )


if __name__ == "__main__":
    main()
