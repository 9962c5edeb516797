"""`studio check`: its flags and the run; the work itself is studio/runs/check.py."""

from __future__ import annotations

import json
from pathlib import Path

from studio.core import flags
from studio.core.errors import StudioError


def add_parser(sub) -> None:
    p = sub.add_parser(
        "check",
        help="will this task teach? a minute of random (and oracle) episodes, the figures and what to fix",
        description=(
            "Run an env for about a minute before anyone teaches it: random episodes (uniform actions in [-1, 1]) and, "
            "where there is an oracle, the oracle's, on the same env seeds. It prints the action dimensions with their "
            "bounds and keys; the episode lengths and how they ended; the returns of the oracle and of a random policy; "
            "how much the agent's 64x64 frame changes between steps (the mean absolute change of a pixel, the pixels "
            "that change by more than 8 gray levels a step, the share of pixels that ever change); and the time a step "
            "takes. Then, for --world-model-seconds, it trains the world model on the random frames with simulate's "
            "trainer and prints its next-frame error on two random episodes it did not train on, beside copying the frame. It warns "
            "where the frame hardly changes, where what moves is too small to see at 64x64, where the oracle is no "
            "better than random, where episodes never end or last long, and where a step is too slow for 20 Hz. "
            "A bad env id or oracle is an error (exit code 2); a task with warnings still exits 0. "
            "docs/guides/tasks.md explains each figure and warning."
        ),
        formatter_class=flags.HelpFormatter,
    )
    p.add_argument(
        "--env",
        required=True,
        help="a task (pendulum, mountaincar, carracing, conveyor, lunarlander, "
        "lunarlander-pad, lunarlander-full, pusht, pusht-full) or any gymnasium id (module:EnvName-v0 too)",
    )
    p.add_argument(
        "--oracle",
        default=None,
        help="module:function(env) -> action in the env's units, or a task name; default: the task's own, where it has one",
    )
    p.add_argument("--episodes", type=int, default=20, help="at most this many episodes of each policy")
    p.add_argument("--seconds", type=float, default=60.0, help="seconds for the episodes, shared between random and the oracle")
    p.add_argument(
        "--world-model-seconds",
        type=float,
        default=30.0,
        help="train the world model on the random frames for this long, then compare its next-frame error with copying the frame; 0: skip",
    )
    p.add_argument("--episode-steps", type=int, default=None, help="episode length; default: the task's")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the figures and the warnings to FILE")
    p.set_defaults(run=run)


def run(args) -> int:
    from studio.runs.check import check

    if args.episodes < 1:
        raise StudioError(f"--episodes must be >= 1, got {args.episodes}")
    if not args.seconds > 0:
        raise StudioError(f"--seconds must be > 0, got {args.seconds}")
    if not args.world_model_seconds >= 0:
        raise StudioError(f"--world-model-seconds must be >= 0, got {args.world_model_seconds}")
    if args.episode_steps is not None and args.episode_steps < 1:
        raise StudioError(f"--episode-steps must be >= 1, got {args.episode_steps}")
    if args.json is not None and not args.json.parent.is_dir():
        raise StudioError(f"--json {args.json}: its folder {args.json.parent} does not exist")
    report = check(
        args.env,
        oracle_name=args.oracle,
        episodes=args.episodes,
        seconds=args.seconds,
        world_model_seconds=args.world_model_seconds,
        episode_steps=args.episode_steps,
    )
    print("\n".join(report.lines()))
    if args.json is not None:
        try:
            args.json.write_text(json.dumps(report.to_dict(), indent=1) + "\n", encoding="utf-8")
        except OSError as exc:
            raise StudioError(f"--json {args.json}: cannot be written ({exc.strerror or exc})") from None
    return 0
