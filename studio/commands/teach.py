"""`studio teach`: its flags (the simulated teacher's group) and the run; the client is studio/runs/teach.py."""

from __future__ import annotations

import os

from studio.core import flags
from studio.core.errors import StudioError

# every teacher flag but --exact-labels: a served D-COACH session reads h only (studio.runtime.keys.interpret)
TEACH_TEACHER = flags.TEACHER.only(
    *(f.field for f in flags.TEACHER.flags if f.field != "exact_labels"),
    title="simulated teacher (defaults: the task's, as studio simulate)",
)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "teach",
        help="the scripted teacher: correct a running `studio serve` over its teacher API",
        description=(
            "Connect to a running `studio serve` (started with --allow-scripted-teacher, so that it sends the true state) "
            "and answer every step with the same simulated teacher that `studio simulate` uses: D-COACH corrections "
            "h = sign(a_teacher - a_agent) with probability alpha*exp(-lambda*t), HG-DAgger takeovers, DAgger labels. "
            "With `studio serve --clock lockstep` the pair reproduces a `studio simulate` run of the same seed. "
            "Reconnects when the server restarts; ends when the session ends."
        ),
        formatter_class=flags.HelpFormatter,
    )
    p.add_argument("--url", default="http://127.0.0.1:8081", help="the server's API address (studio serve --api-port)")
    p.add_argument(
        "--oracle",
        default=None,
        help="pendulum, mountaincar, carracing or module:function(env) -> action in env units (default: the server's env)",
    )
    p.add_argument("--seed", type=int, default=None, help="seed of the teacher's random draws (default: the session's seed, as simulate)")
    p.add_argument("--token", default=None, help="the server's --token (default: the STUDIO_TOKEN environment variable)")
    p.add_argument("--wait-seconds", type=float, default=60.0, help="give up after this long without reaching the server")
    p.add_argument(
        "--follow",
        action="store_true",
        help="after a session ends, teach the server's next one too (a study's phases); end when the server goes",
    )
    flags.add_group(p, TEACH_TEACHER)
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(run=run)


def run(args) -> int:
    from studio.core.config import TeacherConfig, override
    from studio.runs.teach import TeachOptions, teach

    if args.wait_seconds <= 0:
        raise StudioError(f"--wait-seconds must be > 0, got {args.wait_seconds}")
    overrides = {k: v for k, v in flags.values(args, TEACH_TEACHER).items() if v is not None}
    override(TeacherConfig(), **overrides)  # fail fast on bad values, before connecting
    token = args.token if args.token is not None else os.environ.get("STUDIO_TOKEN") or None
    return teach(
        TeachOptions(
            url=args.url,
            oracle=args.oracle,
            teacher=overrides,
            seed=args.seed,
            token=token,
            wait_seconds=args.wait_seconds,
            quiet=args.quiet,
            follow=args.follow,
        )
    )
