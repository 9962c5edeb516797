"""`studio replay`: a recorded session in the browser (the page is studio/ui/replay.py)."""

from __future__ import annotations

from studio.commands.common import add_sessions_flag
from studio.core import flags
from studio.core.errors import StudioError


def add_parser(sub) -> None:
    p = sub.add_parser(
        "replay",
        help="scrub through a recorded session in the browser",
        description=(
            "Serve a page (http://127.0.0.1:PORT) that replays one session: the network's input and the world "
            "model's prediction at each step, the agent's and the executed action, the feedback and who gave it, "
            "a feedback timeline and the return per episode, with a slider, play, and jumps between corrections. "
            "Crashed sessions replay as far as they were recorded. Ctrl-C stops."
        ),
        formatter_class=flags.HelpFormatter,
    )
    p.add_argument("session", metavar="SESSION_ID", help="a folder name under --sessions (see `studio sessions`)")
    add_sessions_flag(p)
    p.add_argument("--port", type=int, default=8080, help="port of the page")
    p.add_argument("--open", action="store_true", help="also open the page in this machine's web browser")
    p.set_defaults(run=run)


def run(args) -> int:
    import signal
    import threading
    import webbrowser

    from studio.runs.serve import check_port_free
    from studio.sessions.catalog import session_folder
    from studio.ui.replay import ReplayApp

    folder = session_folder(args.sessions, args.session)
    if not 1 <= args.port <= 65535:
        raise StudioError(f"--port must be in 1..65535, got {args.port}")
    check_port_free("127.0.0.1", args.port, "--port")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    app = ReplayApp(folder, port=args.port)
    url = f"http://127.0.0.1:{args.port}"
    print(f"studio: replaying {folder.name} ({app.count} steps) at {url}; Ctrl-C stops", flush=True)
    if args.open:
        webbrowser.open(url)
    try:
        stop.wait()
    finally:
        app.close()
    return 0
