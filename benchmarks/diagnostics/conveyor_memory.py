"""How much memory does the orange selector ask for? Hand-written policies with more or less of it.

    python benchmarks/diagnostics/conveyor_memory.py [--slots 16 36] [--episodes 5] [--no-record]

Each policy sees the true belt (no learning) and steers the end effector across it, always on the
belt (the first stage: oranges only). What differs is what it may remember:

- ``memoryless``: the x of the lowest orange in the camera's window, or stay where it is when the
  window shows none. The best a policy without memory can do, roughly.
- ``one object``: the x of the orange that left the window last, while it is still on its way to
  the line (a memory of one object); otherwise as ``memoryless``.
- ``oracle``: studio's simulated teacher, which sees everything.

``--slots`` sets the belt's spacing (``conveyor.SLOT_STEPS``) for the run: with slots 16 steps apart
up to two oranges are out of sight between the window and the line, and a memory of one is not
enough. Appends one row per spacing to benchmarks/results/records.md unless --no-record.
"""

from __future__ import annotations

import argparse
import platform
import sys
from datetime import date
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

from record import append_row  # noqa: E402

SECTION = "The orange selector, one object in the gap (`benchmarks/diagnostics/conveyor_memory.py`)"


def memoryless(belt) -> float:
    from studio.envs import conveyor

    seen = [x for kind, x, y in belt.upcoming() if kind == conveyor.ORANGE and y < conveyor.CAMERA_ROWS]
    return conveyor.action_from_x(seen[0] if seen else belt.ee_x)  # upcoming() lists the lowest first


def one_object(belt) -> float:
    from studio.envs import conveyor

    hidden = [x for kind, x, y in belt.upcoming() if kind == conveyor.ORANGE and y >= conveyor.CAMERA_ROWS]
    return conveyor.action_from_x(hidden[-1]) if hidden else memoryless(belt)  # the last to leave the window


def oracle(belt) -> float:
    from studio.teachers.oracles import conveyor_oracle

    return float(conveyor_oracle(belt)[0])


POLICIES = {"memoryless": memoryless, "one object": one_object, "oracle": oracle}


def selection_rate(policy, episodes: int) -> tuple[float, int]:
    """Selected / crossed oranges over ``episodes`` 600-step first-stage episodes (seeds 1000000, ...)."""
    from studio.envs import conveyor

    selected = total = 0
    for episode in range(episodes):
        belt = conveyor.Conveyor(pears=False)
        belt.reset(seed=1_000_000 + episode)
        for _ in range(600):
            belt.step(np.array([policy(belt), -1.0]))
        selected += belt.counts["oranges_selected"]
        total += belt.counts["oranges_total"]
    return selected / max(total, 1), total


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--slots", type=int, nargs="+", default=[16, 36], help="steps between slots on the belt")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args(argv)
    if min(args.slots) < 1 or args.episodes < 1:
        parser.error("--slots and --episodes must be >= 1")

    from studio.envs import conveyor

    default = conveyor.SLOT_STEPS
    try:
        for slots in args.slots:
            conveyor.SLOT_STEPS = slots
            rates = {name: selection_rate(policy, args.episodes) for name, policy in POLICIES.items()}
            oranges = rates["oracle"][1]
            print(
                f"slots {slots:3d} steps apart ({oranges} oranges): "
                + ", ".join(f"{name} {rate:.2f}" for name, (rate, _) in rates.items()),
                flush=True,
            )
            if not args.no_record:
                command = "python benchmarks/diagnostics/conveyor_memory.py " + " ".join(argv if argv is not None else sys.argv[1:])
                append_row(
                    SECTION,
                    ["date", "command", "machine", "slots (steps apart)", "oranges", *(f"{name}: selected" for name in POLICIES)],
                    [
                        str(date.today()),
                        f"`{command.strip()}`",
                        f"{platform.machine()}",
                        str(slots),
                        str(oranges),
                        *(f"{rate:.2f}" for rate, _ in rates.values()),
                    ],
                )
    finally:
        conveyor.SLOT_STEPS = default
    return 0


if __name__ == "__main__":
    sys.exit(main())
