"""`studio export`: one recorded session as CSV or a Minari dataset (studio/sessions/export.py)."""

from __future__ import annotations

from pathlib import Path

from studio.commands.common import add_sessions_flag, check_output_folder
from studio.core import flags


def add_parser(sub) -> None:
    from studio.sessions.export import FORMATS

    p = sub.add_parser(
        "export",
        help="a recorded session as CSV or a Minari dataset",
        description=(
            "Export one session. csv: OUT/steps.csv (one row per step: actions, feedback, teacher source, "
            "reward, true state; no images) and OUT/episodes.csv. minari: a Minari dataset (hdf5, lossless "
            "images) under OUT, loadable with minari.load_dataset(ID) once MINARI_DATASETS_PATH=OUT; "
            "feedback, teacher source and predicted frames are in its infos. Crashed sessions export as far "
            "as they were recorded."
        ),
        formatter_class=flags.HelpFormatter,
    )
    p.add_argument("session", metavar="SESSION_ID", help="a folder name under --sessions (see `studio sessions`)")
    p.add_argument("--format", default="csv", choices=FORMATS)
    add_sessions_flag(p)
    p.add_argument("--out", type=Path, default=None, help="output folder (default: exports/SESSION_ID)")
    p.add_argument("--dataset-id", default=None, help="minari: the dataset id (default: studio/ENV/SESSION_ID-v0)")
    p.set_defaults(run=run)


def run(args) -> int:
    from studio.sessions.catalog import session_folder
    from studio.sessions.export import export_csv, export_minari

    folder = session_folder(args.sessions, args.session)
    out = args.out or Path("exports") / args.session
    check_output_folder(out)
    if args.format == "csv":
        for path in export_csv(folder, out):
            print(f"wrote {path}")
        return 0
    dataset_id, path = export_minari(folder, out, args.dataset_id)
    print(
        f"wrote the Minari dataset {dataset_id} to {path}; load it with: "
        f"MINARI_DATASETS_PATH={out} python -c \"import minari; print(minari.load_dataset('{dataset_id}'))\""
    )
    return 0
