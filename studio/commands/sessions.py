"""`studio sessions`: list the recorded sessions as a table or JSON."""

from __future__ import annotations

import json

from studio.commands.common import add_sessions_flag
from studio.core import flags
from studio.core.errors import StudioError


def add_parser(sub) -> None:
    p = sub.add_parser(
        "sessions",
        help="list the recorded sessions (participant, env, method, steps, status)",
        description=(
            "List the session folders under --sessions, oldest first. A session whose process died without "
            "closing it shows as 'crashed' (its folder is complete up to its last second); one whose "
            "session.json cannot be read shows as 'unreadable' with the reason."
        ),
        formatter_class=flags.HelpFormatter,
    )
    add_sessions_flag(p)
    p.add_argument("--json", action="store_true", help="print JSON (one list) instead of a table")
    p.set_defaults(run=run)


def run(args) -> int:
    import datetime

    from studio.sessions.catalog import list_sessions

    if not args.sessions.is_dir():
        raise StudioError(f"--sessions {args.sessions}: no such folder")
    rows = list_sessions(args.sessions)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    if not rows:
        print(f"no sessions in {args.sessions}")
        return 0
    table = [("id", "participant", "env", "method", "steps", "status", "started")]
    for row in rows:
        started = row.get("started")
        when = datetime.datetime.fromtimestamp(started).strftime("%Y-%m-%d %H:%M") if isinstance(started, (int, float)) else ""
        table.append(
            (
                row["id"],
                row.get("participant") or "-",
                row.get("env") or "",
                row.get("method") or "",
                "" if row.get("steps") is None else str(row["steps"]),
                row["status"] + (f" ({row['error']})" if row.get("error") else ""),
                when,
            )
        )
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]) - 1)]
    for r in table:
        print("  ".join(cell.ljust(width) for cell, width in zip(r, widths)) + "  " + r[-1])
    return 0
