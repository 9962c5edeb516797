"""`studio report`: simulate runs side by side, a sweep (studio/sweep/report.py) or a user study
(studio/study/report.py)."""

from __future__ import annotations

import sys
from pathlib import Path

from studio.commands.common import add_sessions_flag, add_studies_flag, check_output_folder
from studio.core import flags
from studio.core.errors import StudioError


def add_parser(sub) -> None:
    p = sub.add_parser(
        "report",
        help="compare simulate runs (one plot, one table), or report a user study (--study)",
        description=(
            "Put several `studio simulate` runs of one env side by side. Writes FOLDER/curves.png (every run's "
            "mean return with its min-max band), FOLDER/table.md, FOLDER/table.csv and FOLDER/report.json: "
            "per run the final normalised return (mean, min and max over seeds), final return, feedback steps, "
            "steps to a normalised mean of 0.9 and wall time; with --normalize-to, the final return as "
            "(R - R_random) / (R_ref - R_random), as the paper's Table I does with DAgger-Full. With --study NAME "
            "it reports a user study instead: FOLDER/report.md, curves.png, success.png, tlx.png, episodes.csv, answers.csv. "
            "Given one folder written by `studio sweep --out`, it reports the sweep (default --out SWEEP_DIR/report): per "
            "configuration the seeds pooled, 95 % bootstrap intervals, one curves_ENV.png per env, and table.md with the "
            "paper's numbers beside ours."
        ),
        formatter_class=flags.HelpFormatter,
    )
    p.add_argument(
        "runs",
        nargs="*",
        type=Path,
        metavar="RUN_DIR",
        help="folders written by `studio simulate --out`, or one folder written by `studio sweep --out` (its "
        "configurations pooled over seeds, with bootstrap intervals and the paper's numbers; default --out SWEEP_DIR/report)",
    )
    p.add_argument(
        "--study",
        default=None,
        metavar="NAME",
        help="report a user study instead: learning curves and success per condition, feedback, NASA-TLX, "
        "preferences, tidy CSVs (see --studies, --sessions)",
    )
    add_studies_flag(p, "with --study: the folder that holds the studies")
    add_sessions_flag(p, "with --study: the folder of the recorded sessions")
    p.add_argument(
        "--pilot",
        action="store_true",
        help="with --study: report the pilot runs (studies/NAME/pilot, their sessions in pilot/sessions) instead, marked as such",
    )
    p.add_argument("--out", type=Path, default=None, help="output folder (required, except for a sweep folder)")
    p.add_argument("--title", default=None, help="title of the plot and the table (default: the env and the number of runs)")
    p.add_argument(
        "--normalize-to",
        type=Path,
        default=None,
        metavar="RUN_DIR",
        help="the run whose final return scores 1 in the vs-reference column (e.g. the dagger/full run)",
    )
    p.set_defaults(run=run)


def run(args) -> int:
    if args.study is None and len(args.runs) == 1 and (args.runs[0] / "sweep.json").is_file():
        return _run_sweep_report(args)
    from studio.results.report import load_runs, write_report

    if args.out is None:
        raise StudioError("give the output folder: --out FOLDER")
    if args.study is not None:
        return _run_study_report(args)
    if not args.runs:
        raise StudioError("give the simulate run folders to compare (RUN_DIR ...), or --study NAME")

    runs, reference = load_runs(args.runs, args.normalize_to)
    check_output_folder(args.out)
    write_report(args.out, runs, reference=reference, title=args.title)
    print((args.out / "table.md").read_text(), end="")
    print(f"wrote {args.out / 'table.md'}, {args.out / 'table.csv'}, {args.out / 'report.json'}, {args.out / 'curves.png'}")
    return 0


def _run_sweep_report(args) -> int:
    from studio.sweep.report import write_sweep_report  # reads summary.json files: no torch

    if args.normalize_to is not None or args.title is not None:
        raise StudioError(
            "a sweep report normalises to each env's dagger/full configuration and titles itself: drop --normalize-to and --title"
        )
    if args.out is not None:
        check_output_folder(args.out)
    out, _ = write_sweep_report(args.runs[0], args.out)
    print((out / "table.md").read_text(), end="")
    print(f"wrote {out / 'table.md'}, {out / 'table.csv'}, {out / 'report.json'} and the curves_<env>.png plots in {out}")
    return 0


def _run_study_report(args) -> int:
    from studio.study.config import load_study, pilot_sessions
    from studio.study.report import write_study_report

    if args.runs:
        raise StudioError("--study reports a study: drop the RUN_DIR arguments")
    study = load_study(args.studies, args.study)
    check_output_folder(args.out)
    sessions = pilot_sessions(args.studies, study.name) if args.pilot else args.sessions
    summary = write_study_report(study, args.studies, sessions, args.out, pilot=args.pilot)
    print((args.out / "report.md").read_text(), end="")
    print(f"wrote {args.out / 'report.md'}, curves.png, participants.png, success.png, tlx.png, episodes.csv, answers.csv, statistics.csv")
    for problem in summary["problems"]:
        print(f"studio: warning: {problem}", file=sys.stderr)
    return 0
