"""`studio sweep`: its flags and the run; the spec, the plan and the backends are studio/sweep.py."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from studio.commands.common import check_output_folder
from studio.core import flags


def add_parser(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="many simulate runs from a TOML grid, on a local pool or a Ray cluster; resumable",
        description=(
            "Run every seed of every configuration of SPEC (a TOML file: [base] holds simulate's options by their "
            "config field names, [grid] lists of values to cross and `seeds`, a count or a list) as one "
            "`studio simulate` run each, into OUT/runs/NAME, NAME ending in a hash of the run's full configuration. "
            "Finished runs are never redone: after Ctrl-C, a kill or a lost worker, the same command continues. "
            "Report with `studio report OUT`."
        ),
        formatter_class=flags.HelpFormatter,
    )
    p.add_argument("spec", type=Path, metavar="SPEC", help="the sweep's TOML file")
    p.add_argument("--out", type=Path, required=True, help="the sweep folder (created; reused to continue)")
    p.add_argument(
        "--backend",
        default="local",
        choices=("local", "ray"),
        help="local: --workers processes here; ray: one Ray task per run (pip install -e '.[ray]')",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local: parallel processes (default 1); ray without --address: CPUs of the local Ray it starts (default all)",
    )
    p.add_argument(
        "--address",
        default=None,
        help="ray: the cluster to join (e.g. auto, or HEAD_IP:6379 from `ray start --head`); default: start a local Ray",
    )
    p.add_argument("--dry-run", action="store_true", help="check SPEC and list the runs (finished or to run); run nothing")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def run(args) -> int:
    from studio.sweep import check_backend, check_environments, describe_plan, load_spec, plan, run_sweep

    check_backend(args.backend, args.workers, args.address)
    spec = load_spec(args.spec)
    runs = plan(spec)
    check_environments(spec, runs)
    if args.dry_run:
        print(describe_plan(args.out, runs))
        return 0
    check_output_folder(args.out)
    outcome = run_sweep(spec, args.out, backend=args.backend, workers=args.workers, address=args.address, show_progress=not args.quiet)
    print(json.dumps(outcome.line()))
    if outcome.failed:
        print(
            f"studio: {len(outcome.failed)} run(s) failed (tracebacks in {args.out / 'failures'}); the same command runs them again",
            file=sys.stderr,
        )
        return 1
    print(f"wrote {outcome.total} runs under {args.out / 'runs'}; `studio report {args.out}` compares them")
    return 0
