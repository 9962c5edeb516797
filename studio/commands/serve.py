"""`studio serve`: its flags, the checks before serving, and the two other ways in (--resume, --study);
the server itself is studio/runs/serve.py."""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path

from studio.commands.common import (
    WORLD_MODEL_HELP,
    add_stage_flags,
    add_studies_flag,
    check_output_folder,
    curriculum_config,
    read_world_model_init,
)
from studio.core import flags
from studio.core.errors import StudioError

SERVE_MODEL = flags.MODEL.only("arch", "wm_target", "precision")
SERVE_WORLD_MODEL = flags.WORLD_MODEL.only(
    "feature_refresh", "policy_share", "wm_floor", "rest_after", "batch_sequences", "targets_per_sequence"
)
SERVE_LOCKSTEP_WORLD_MODEL = flags.WORLD_MODEL.only(
    "updates_per_step",
    updates_per_step={"extra": "lockstep only: in real time the world model trains with whatever time the policy leaves"},
)
RULE_SETTINGS = tuple(flags.defaults(flags.DCOACH, flags.IMITATION))  # a resumed or a study's session keeps its own
SERVE_GROUPS = (
    flags.SERVE,
    SERVE_MODEL,
    SERVE_WORLD_MODEL,
    flags.DCOACH,
    flags.IMITATION,
    flags.SERVE_AUTOMATION,
    SERVE_LOCKSTEP_WORLD_MODEL,
    flags.STAGES,
)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "serve",
        help="the teaching studio in the browser (http://127.0.0.1:8080)",
        description=(
            "Serve the teaching studio: the agent acts at 20 Hz from camera frames; you correct it with the "
            "arrow keys or the on-screen buttons (hold = keep correcting). The world model and the policy learn "
            "in a background thread. Every session is recorded under --sessions. Stop with Ctrl-C."
        ),
        formatter_class=flags.HelpFormatter,
    )
    flags.add_group(p, flags.SERVE)
    flags.add_group(p, SERVE_MODEL)
    flags.add_group(p, SERVE_WORLD_MODEL)
    flags.add_group(p, flags.DCOACH)  # the learning rules' settings, as simulate takes them
    flags.add_group(p, flags.IMITATION)
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address the API listens on; anything but loopback needs --token (the browser UI stays on 127.0.0.1)",
    )
    p.add_argument(
        "--token",
        default=None,
        help="a secret every API request and websocket must present (Authorization: Bearer TOKEN or ?token=TOKEN); "
        "default: the STUDIO_TOKEN environment variable, if set",
    )
    p.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME",
        help="another name this server answers to (repeatable); it always answers to 127.0.0.1, localhost, ::1 "
        "and --host. Requests naming any other Host get 400 (what stops a DNS-rebinding page)",
    )
    p.add_argument(
        "--allow-origin",
        action="append",
        default=[],
        metavar="URL",
        help="a web origin (e.g. http://lab-kiosk:9000) whose pages may also open the studio's websockets and "
        "call its API (repeatable); by default only the studio's own page may",
    )
    p.add_argument("--open", action="store_true", help="open the page (its address, with its key) in the default browser")
    p.add_argument("--port", type=int, default=8080, help="port of the browser UI")
    p.add_argument("--api-port", type=int, default=8081, help="port of the API (the page's key channel)")
    p.add_argument(
        "--world-model",
        type=Path,
        default=None,
        metavar="PATH",
        help=WORLD_MODEL_HELP + "; session.json records it (world_model_init). Not with --resume or --study",
    )
    p.add_argument(
        "--resume",
        default=None,
        metavar="SESSION_ID",
        help="continue a recorded session (crashed or closed) from its last checkpoint: its env, method, "
        "seed and settings, its network, optimisers and buffers; the step count and curves go on",
    )
    st = p.add_argument_group("user studies (see `studio study`)")
    st.add_argument(
        "--study",
        default=None,
        metavar="NAME",
        help="lead --participant through study NAME: consent, form, then per condition instructions, practice, "
        "the timed session and NASA-TLX, then the preference, in the browser; a restart resumes at the "
        "recorded step. With --no-browser-ui it is answered over the API (GET /api/study, POST /api/study/answer)",
    )
    add_studies_flag(st)
    st.add_argument(
        "--pilot",
        action="store_true",
        help="a dry run, kept apart from the participants: progress in studies/NAME/pilot/participants, sessions "
        "in studies/NAME/pilot/sessions; status and report leave it out (report --pilot shows it). "
        "Needed with --clock lockstep or --allow-scripted-teacher: a scripted teacher is no participant",
    )
    auto = flags.add_group(p, flags.SERVE_AUTOMATION)
    auto.add_argument("--no-browser-ui", action="store_true", help="run only the API (no viser page on --port)")
    flags.add_group(auto, SERVE_LOCKSTEP_WORLD_MODEL)
    add_stage_flags(
        p,
        "real time: NAME,NAME (default: all the env's declared stages, in order; 'none' for none), moved on "
        "with the page's Next stage button; lockstep: NAME:STEPS,... as simulate (default none)",
    )
    p.set_defaults(run=run)


def run(args) -> int:
    import re

    from studio.core.config import serve_config, task_defaults
    from studio.envs import make_env
    from studio.runs.serve import is_loopback, serve

    token = args.token if args.token is not None else os.environ.get("STUDIO_TOKEN") or None
    if token is not None and not re.fullmatch(r"[A-Za-z0-9_.~-]{16,256}", token):
        raise StudioError(
            "--token must be 16-256 of A-Z a-z 0-9 _ . ~ - (e.g. python -c 'import secrets; print(secrets.token_urlsafe(24))')"
        )
    if not is_loopback(args.host) and token is None:
        raise StudioError(
            f"--host {args.host}: listening beyond this machine needs --token (or STUDIO_TOKEN), "
            "e.g. --token $(python -c 'import secrets; print(secrets.token_urlsafe(24))')"
        )
    for flag, port in (("--port", args.port), ("--api-port", args.api_port)):
        if not 1 <= port <= 65535:
            raise StudioError(f"{flag} must be in 1..65535, got {port}")
    if args.port == args.api_port:
        raise StudioError("--port and --api-port must differ")
    args.doors = _doors(args)
    if args.participant is not None and not re.fullmatch(r"[A-Za-z0-9_-]{1,32}", args.participant):
        raise StudioError(f"--participant {args.participant!r}: use 1-32 letters, digits, '_' or '-' (a pseudonymous id, e.g. P03)")
    if args.world_model is not None and (args.resume is not None or args.study is not None):
        raise StudioError(
            "--world-model starts a new session from a saved world model: a resumed session goes on with its "
            "checkpoint's, and a study pins its sessions' settings in the study file; drop --world-model"
        )
    if args.resume is not None:
        return _resume_serve(args, token)
    if args.study is not None:
        return _study_serve(args, token)
    if args.pilot:
        raise StudioError("--pilot marks a dry run of a study: use it with --study NAME --participant ID")
    env = make_env(args.env, episode_steps=args.episode_steps)  # fail fast on a bad env id
    action_dim = env.action_dim
    env.close()
    check_output_folder(args.sessions)
    if args.clock != "lockstep" and (args.steps is not None):
        raise StudioError("--steps applies to --clock lockstep only (a real-time session runs until Ctrl-C)")
    if args.stages is None and args.clock == "realtime":  # a person teaches the env's stages in turn, if it has some
        from studio.envs.stages import declared_stages

        declared = declared_stages(env)
        args.stages = ",".join(s.name for s in declared) if declared else None
    if args.stages == "none":
        args.stages = None
    curriculum = curriculum_config(args, steps=args.clock == "lockstep")
    own = {**flags.values(args, flags.SERVE), **flags.values(args, flags.SERVE_AUTOMATION)}
    own["sessions_dir"] = str(own["sessions_dir"])
    if own["steps"] is None and curriculum is not None:
        own["steps"] = curriculum.total_steps
    defaults = task_defaults(args.env)
    config = serve_config(
        **own,
        curriculum=curriculum,
        model=flags.build(args, SERVE_MODEL, defaults.model),
        dcoach=flags.build(args, flags.DCOACH, defaults.dcoach),
        imitation=flags.build(args, flags.IMITATION, defaults.imitation),
        world_model=flags.build(args, SERVE_LOCKSTEP_WORLD_MODEL, flags.build(args, SERVE_WORLD_MODEL, defaults.world_model)),
    )
    world_model_init = read_world_model_init(args.world_model, config.env, config.model, action_dim)
    serve(
        config,
        host=args.host,
        port=args.port,
        api_port=args.api_port,
        token=token,
        browser_ui=not args.no_browser_ui and args.clock == "realtime",
        world_model_init=world_model_init,
        **args.doors,
    )
    return 0


def _doors(args) -> dict:
    """--allow-host, --allow-origin and --open, checked: serve()'s keyword arguments."""
    import re
    from urllib.parse import urlsplit

    for name in args.allow_host:
        if not re.fullmatch(r"[A-Za-z0-9.:-]{1,253}", name) or name.strip(".:") == "":
            raise StudioError(f"--allow-host {name!r}: give a host name or address, e.g. --allow-host lab-pc.local (no port, no scheme)")
    for origin in args.allow_origin:
        url = urlsplit(origin)
        if url.scheme not in ("http", "https") or not url.hostname or url.path not in ("", "/") or url.query:
            raise StudioError(
                f"--allow-origin {origin!r}: give a web origin, a scheme, a host and an optional port, "
                "e.g. --allow-origin http://lab-kiosk:9000"
            )
    return {"allow_hosts": tuple(args.allow_host), "allow_origins": tuple(args.allow_origin), "open_page": args.open}


def _changed(args, *dests: str) -> list[str]:
    """The serve flags among ``dests`` that the user set to something other than their default."""
    defaults = flags.defaults(*SERVE_GROUPS)
    return ["--" + dest.replace("_", "-") for dest in dests if getattr(args, dest) != defaults[dest]]


def _study_serve(args, token: str | None) -> int:
    from studio.core.config import serve_config
    from studio.runs.serve import serve
    from studio.study.config import data_folder, load_study, pilot_sessions
    from studio.study.withdraw import read_withdrawals

    study = load_study(args.studies, args.study)
    if args.participant is None:
        raise StudioError(f"--study {args.study} needs --participant (one of {', '.join(study.participants)})")
    order = study.order(args.participant)  # a clear error for an unknown or malformed id
    chosen = _changed(args, "env", "method", "steps", *RULE_SETTINGS)
    if chosen:
        raise StudioError(f"--study takes the env, methods, durations and learning settings from the study file: drop {', '.join(chosen)}")
    _refuse_unpinned(args, study)
    scripted = [
        flag
        for flag, on in (("--clock lockstep", args.clock == "lockstep"), ("--allow-scripted-teacher", args.allow_scripted_teacher))
        if on
    ]
    if scripted and not args.pilot:
        raise StudioError(
            f"{' and '.join(scripted)}: a scripted teacher is no participant; add --pilot, which keeps the run "
            f"in {data_folder(args.studies, study.name, pilot=True)}, apart from the participants"
        )
    if args.pilot:
        sessions = pilot_sessions(args.studies, study.name)
        if "sessions" in _typed_serve_options(args):
            raise StudioError(f"--pilot records its sessions in {sessions}, apart from the participants': drop --sessions")
    else:
        withdrawn = read_withdrawals(args.studies, study).get(args.participant)
        if withdrawn is not None:
            raise StudioError(
                f"{args.participant} withdrew from study {study.name} ({withdrawn.get('withdrawn_at_utc', '')}) and "
                "their data was deleted: give a new person a new id (add one to the study file), or use --pilot for a dry run"
            )
        sessions = args.sessions
    check_output_folder(sessions)
    base = serve_config(
        env=study.env,
        method=order[0],
        sessions_dir=str(sessions),
        clock=args.clock,
        allow_scripted_teacher=args.allow_scripted_teacher,
        answer_timeout=args.answer_timeout,
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
    )
    base = study.session_config(base, args.participant, order[0])  # what the study pins, whatever the flags' defaults
    serve(
        base,
        host=args.host,
        port=args.port,
        api_port=args.api_port,
        token=token,
        browser_ui=not args.no_browser_ui,
        study={"study": study, "participant": args.participant, "studies": args.studies, "pilot": args.pilot},
        **args.doors,
    )
    return 0


def _typed_serve_options(args) -> set[str]:
    """The dests of the serve options typed on the command line (argparse fills in the others'
    defaults, so a typed default cannot be told from an untyped one by its value)."""
    sub = argparse.ArgumentParser().add_subparsers()
    add_parser(sub)
    parser = sub.choices["serve"]
    options = [a for a in parser._actions if a.option_strings]
    argv = getattr(args, "argv", None)
    if not argv or "serve" not in argv:  # not from main(): a value other than the default counts as typed
        return {a.dest for a in options if getattr(args, a.dest, a.default) != a.default}
    for action in options:
        action.default = argparse.SUPPRESS
    typed, _ = parser.parse_known_args(argv[argv.index("serve") + 1 :])
    return {a.dest for a in options} & set(vars(typed))


def _refuse_unpinned(args, study) -> None:
    """A flag that contradicts what the study file pins (for this participant) is an error naming both."""
    from studio.study.config import PINNED_FLAGS, study_path

    typed, pinned = _typed_serve_options(args), study.pinned(args.participant)
    for dest, flag in PINNED_FLAGS.items():
        if dest in typed and getattr(args, dest) != pinned[dest]:
            whose = f" for {args.participant}" if dest == "seed" else ""
            how = f" (episode_seconds {study.episode_seconds:g} x hz {study.settings.hz:g})" if dest == "episode_steps" else ""
            raise StudioError(
                f"{flag} {getattr(args, dest)} contradicts study {study.name}, which pins {dest} = "
                f"{pinned[dest]}{whose}{how} in {study_path(args.studies, study.name)}: drop {flag} (every "
                "participant gets the pinned value), or change the study file before anyone takes part"
            )


def _resume_serve(args, token: str | None) -> int:
    from studio.core.config import serve_config_from_dict
    from studio.runs.serve import serve
    from studio.sessions.catalog import effective_status, read_metadata, session_folder

    chosen = _changed(
        args,
        "env",
        "method",
        "arch",
        "seed",
        "episode_steps",
        "clock",
        "precision",
        "feature_refresh",
        "policy_share",
        "wm_floor",
        "rest_after",
        *RULE_SETTINGS,
    )
    if chosen:
        raise StudioError(f"--resume continues the session with its own settings: drop {', '.join(chosen)}")
    folder = session_folder(args.sessions, args.resume)
    metadata = read_metadata(folder)
    status = effective_status(metadata)
    if status == "running":
        raise StudioError(f"session {args.resume} is still running (pid {metadata.get('pid')}); stop it before resuming")
    if metadata.get("clock") == "lockstep":
        raise StudioError(f"session {args.resume} ran in lockstep; a lockstep run cannot be resumed (start a new one)")
    config = dataclasses.replace(serve_config_from_dict(metadata.get("config")), sessions_dir=str(args.sessions))
    serve(
        config,
        host=args.host,
        port=args.port,
        api_port=args.api_port,
        token=token,
        browser_ui=not args.no_browser_ui,
        resume=folder,
        **args.doors,
    )
    return 0
