"""`studio calibrate`: its flags and the run; the measurement itself is studio/runs/calibrate.py."""

from __future__ import annotations

import math
import os
import shlex
import sys
from pathlib import Path

from studio.core import flags
from studio.core.errors import StudioError

DEFAULT_OUT = Path("learner-costs.json")
BUSY_CORES = 0.3
"""Other programs' CPU over the window (cores) from which the command warns that they took part."""


def add_parser(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="measure this machine's learner costs (a served session, a key held) for `studio simulate --learner-costs FILE`",
        description=(
            "Measure what `studio serve`'s learner gets on this machine, for `studio simulate` to spend. `studio simulate` "
            "models a served session's learner with a fixed budget per 50 ms step: the learner's time per step, one "
            "world-model iteration, one policy update, one recomputed feature row and one step record, in milliseconds. "
            "The built-in table was measured on a 2-core Intel machine; machines differ. This starts `studio serve` "
            "(pendulum, D-COACH, 20 Hz, its defaults) as its own process, opens the page's connections from this one "
            "(the frames received and decoded, viser's updates, the key socket; no browser is needed, and the browser's "
            "own drawing is not reproduced) and holds ArrowRight for 0.5 s in every 2 s, so D-COACH learns while the "
            "world model trains. After a warm-up (the server starting and the world model beginning to train, about "
            "10-30 s) it reads the learner's time split, its world-model iterations, policy updates and feature rows "
            "per step and its own timers over --seconds, works out the six costs as the built-in table was worked out, "
            "and writes them to --out as JSON, with where and when they were measured. Then "
            "`studio simulate --learner-costs FILE` spends this machine's budget instead of the built-in one. Run it on an otherwise quiet machine; the session is not kept."
        ),
        formatter_class=flags.HelpFormatter,
    )
    p.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        metavar="FILE",
        help="the JSON costs file to write (its folder must exist; an existing file is replaced)",
    )
    p.add_argument(
        "--seconds",
        type=float,
        default=60.0,
        help="seconds of the measured window, after the warm-up (at least 2: one hold; 60 or more for a steady table)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(run=run)


def run(args) -> int:
    from studio.runs.calibrate import HOLD_EVERY, check_costs_path, measure, write_costs

    if not (math.isfinite(args.seconds) and args.seconds >= HOLD_EVERY):
        raise StudioError(f"--seconds must be a number >= {HOLD_EVERY:g}, got {args.seconds}")
    check_costs_path(args.out)
    calibration = measure(args.seconds, progress=not args.quiet)
    write_costs(args.out, calibration.record("studio " + " ".join(shlex.quote(a) for a in args.argv)))
    figures, reading = calibration.figures, calibration.reading
    print(
        f"studio calibrate: {reading.seconds:.0f} s measured, {reading.steps} steps "
        f"({figures['steps_per_second']:.1f} a second), {figures['frames_per_second']:.1f} frames a second to the page, "
        f"{figures['presses']} key holds, the control loop at {figures['loop_priority']} priority; the learner per step: {_fmt(reading.wm_per_step, '.3f')} world-model iterations, "
        f"{_fmt(reading.updates_per_step, '.3f')} policy updates, {_fmt(reading.rows_per_step, '.2f')} feature rows"
    )
    print("\n".join(calibration.table()))
    others, stolen = figures.get("other_programs_cores"), figures.get("stolen_cores")
    if (others or 0) >= BUSY_CORES or (stolen or 0) >= BUSY_CORES:
        print(
            f"warning: while it measured, other programs used {_fmt(others, '.1f')} of this machine's {os.cpu_count()} cores"
            + (f" and the hypervisor took {stolen:.1f}" if (stolen or 0) >= BUSY_CORES else "")
            + ": these costs include their competition (a quiet machine gives the budget `studio serve` gets there alone)",
            file=sys.stderr,
        )
    print(f"wrote {args.out}; use it with `studio simulate --learner-costs {shlex.quote(str(args.out))} ...`")
    return 0


def _fmt(value, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)
