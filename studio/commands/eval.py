"""`studio eval`: a trained policy run alone again (studio/runs/evaluate.py), optionally filmed."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from studio.commands.common import add_sessions_flag
from studio.core import flags
from studio.core.errors import StudioError


def add_parser(sub) -> None:
    p = sub.add_parser(
        "eval",
        help="run a trained policy alone again (a simulate run's or a session's), optionally filmed",
        description=(
            "Evaluate a trained policy as studio simulate evaluates: no teacher, no learning, a fresh memory at "
            "each episode, on simulate's evaluation seeds. SOURCE is a simulate output folder (each seed's "
            "network of its last evaluation, OUT/networks/seed-N.pt: with as many episodes as the run's "
            "--eval-episodes it gives that evaluation's returns again), a session folder, or a session id "
            "under --sessions (its last checkpoint). Prints one JSON object."
        ),
        formatter_class=flags.HelpFormatter,
    )
    p.add_argument("source", metavar="RUN_OR_SESSION", help="a simulate --out folder, a session folder, or a session id")
    p.add_argument("--episodes", type=int, default=3, help="evaluation episodes (seeds 1000000, 1000001, ...)")
    p.add_argument("--seed", type=int, default=None, help="a simulate run's seed to evaluate (default: every seed)")
    p.add_argument(
        "--video",
        type=Path,
        default=None,
        metavar="OUT.mp4",
        help="write the scene of every episode to this mp4 (with several seeds: OUT-seedN.mp4)",
    )
    add_sessions_flag(p)
    p.set_defaults(run=run)


def run(args) -> int:
    from studio.runs.evaluate import evaluate, load_policies, report

    if args.episodes < 1:
        raise StudioError(f"--episodes must be >= 1, got {args.episodes}")
    if args.video is not None and args.video.suffix.lower() != ".mp4":
        raise StudioError(f"--video must name an .mp4 file, got {args.video}")
    policies = load_policies(args.source, sessions=args.sessions, seed=args.seed)
    results = []
    for policy in policies:
        video = args.video
        if video is not None and len(policies) > 1:
            video = video.with_name(f"{video.stem}-seed{policy.seed}{video.suffix}")
        returns, frames = evaluate(policy, args.episodes, video)
        results.append(returns)
        if video is not None:
            print(f"wrote {video} ({frames} frames)", file=sys.stderr)
    print(json.dumps(report(policies, results), indent=2))
    return 0
