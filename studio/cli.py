"""The `studio` command: one entry point, one subcommand per job.

Bad input (unknown env, wrong flag value) prints ``studio: error: ...`` and exits with code 2.

The flags that set a config field are built from the typed configs (``studio.flags``): their help
is the field's docstring in studio/config.py, their default the field's (or each task's, from
``TASK_DEFAULTS``), their type its annotation, and the config is built back from the parsed values
(``flags.build``). Only a command's own options (--out, --quiet, --seeds as a count, --world-model,
ports, ...) are written here. Why an argparse builder rather than ``tyro.cli(Config)``: tyro is not
installed (a new dependency), and it derives flag names from the nested field paths
(``--teacher.decay``) with its own error messages, while scripts, tests and benchmarks call the
existing names (--lambda, --policy-lr, --feedback-buffer) and match the existing argparse errors;
a builder over ``dataclasses.fields`` keeps both and still reads the help from the configs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

from studio import flags
from studio.errors import StudioError

WORLD_MODEL_HELP = ("start from a saved world model (encoder, LSTM, decoder; the policy starts fresh): a `studio pretrain` file, "
                    "a simulate run's OUT/networks/seed-N.pt, or a served session's folder (its last checkpoint), made with "
                    "this run's env and network settings. Default: from nothing, as the paper")


def _simulate_parser(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="train with a simulated teacher, headless; write curves and a summary",
        description=(
            "Train the agent from pixels with a simulated (oracle) teacher, as fast as the CPU allows, "
            "for several seeds. Every --eval-every steps the policy is evaluated alone on fixed "
            "evaluation seeds. Writes OUT/summary.json, OUT/curves.csv and OUT/curves.png."
        ),
        formatter_class=flags.HelpFormatter,
    )
    flags.add_group(p, flags.SIMULATE)
    p.add_argument("--seeds", type=int, default=5, help="number of seeds (first-seed, first-seed+1, ...)")
    p.add_argument("--first-seed", type=int, default=0, help="the first seed")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    flags.add_group(p, flags.MODEL)
    wm = flags.add_group(p, flags.WORLD_MODEL)
    wm.add_argument("--world-model", type=Path, default=None, metavar="PATH",
                    help=WORLD_MODEL_HELP + "; summary.json records it (world_model_init)")
    flags.add_group(p, flags.DCOACH)
    flags.add_group(p, flags.IMITATION)
    flags.add_group(p, flags.TEACHER)
    _add_stage_flags(p, "NAME:STEPS,...: teach the env's declared stages in turn for that many steps each "
                        "(e.g. conveyor: orange:6000,pear:3000); summary.json reports each stage's end")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_run_simulate)


def _add_stage_flags(p, stages_help: str) -> None:
    """--stages and its two options, the same for simulate and serve (CurriculumConfig's fields)."""
    g = flags.add_group(p, flags.STAGES)
    g.add_argument("--stages", default=None, help=stages_help)


def _curriculum(args, *, steps: bool):
    """The CurriculumConfig of --stages (None without it), checked against the env's declared stages."""
    from studio.envs import make_env
    from studio.envs.stages import declared_stages, parse_stages

    if args.stages is None:
        if any(getattr(args, dest) != default for dest, default in flags.defaults(flags.STAGES).items()):
            raise StudioError("--stage-keep and --stage-world-model apply with --stages only")
        return None
    env = make_env(args.env, episode_steps=args.episode_steps)
    try:
        plan = parse_stages(args.stages, declared_stages(env), steps=steps)
    finally:
        env.close()
    return flags.build(args, flags.STAGES, flags.STAGES.config(stages=plan))


def _sweep_parser(sub) -> None:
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
    p.add_argument("--backend", default="local", choices=("local", "ray"),
                   help="local: --workers processes here; ray: one Ray task per run (pip install -e '.[ray]')")
    p.add_argument("--workers", type=int, default=None,
                   help="local: parallel processes (default 1); ray without --address: CPUs of the local Ray it starts (default all)")
    p.add_argument("--address", default=None,
                   help="ray: the cluster to join (e.g. auto, or HEAD_IP:6379 from `ray start --head`); default: start a local Ray")
    p.add_argument("--dry-run", action="store_true", help="check SPEC and list the runs (finished or to run); run nothing")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_run_sweep)


def _run_sweep(args) -> int:
    from studio.sweep import check_backend, check_environments, describe_plan, load_spec, plan, run_sweep

    check_backend(args.backend, args.workers, args.address)
    spec = load_spec(args.spec)
    runs = plan(spec)
    check_environments(spec, runs)
    if args.dry_run:
        print(describe_plan(args.out, runs))
        return 0
    _check_output_folder(args.out)
    outcome = run_sweep(spec, args.out, backend=args.backend, workers=args.workers, address=args.address,
                        show_progress=not args.quiet)
    print(json.dumps(outcome.line()))
    if outcome.failed:
        print(f"studio: {len(outcome.failed)} run(s) failed (tracebacks in {args.out / 'failures'}); "
              "the same command runs them again", file=sys.stderr)
        return 1
    print(f"wrote {outcome.total} runs under {args.out / 'runs'}; `studio report {args.out}` compares them")
    return 0


def _run_simulate(args) -> int:
    from studio.config import SimulateConfig, task_defaults
    from studio.envs import make_env
    from studio.simulate import run, write_outputs
    from studio.teachers import check_oracle, load_oracle

    if args.seeds < 1:
        raise StudioError(f"--seeds must be >= 1, got {args.seeds}")
    defaults = task_defaults(args.env)
    curriculum = _curriculum(args, steps=True)
    top = flags.values(args, flags.SIMULATE)
    if top["steps"] is None:
        top["steps"] = curriculum.total_steps if curriculum is not None else SimulateConfig.steps
    config = SimulateConfig(
        **top,
        curriculum=curriculum,
        seeds=tuple(range(args.first_seed, args.first_seed + args.seeds)),
        model=flags.build(args, flags.MODEL),
        world_model=flags.build(args, flags.WORLD_MODEL),
        dcoach=flags.build(args, flags.DCOACH, defaults.dcoach),
        imitation=flags.build(args, flags.IMITATION, defaults.imitation),
        teacher=flags.build(args, flags.TEACHER, defaults.teacher),
    )
    env = make_env(config.env, episode_steps=config.episode_steps)  # fail fast: bad env id, oracle, world model or --out
    try:
        check_oracle(load_oracle(config.oracle, config.env), env, config.oracle or config.env)
        world_model_init = _world_model_init(args.world_model, config.env, config.model, env.action_dim)
    finally:
        env.close()
    _check_output_folder(args.out)
    summary, results = run(config, show_progress=not args.quiet, world_model_init=world_model_init)
    write_outputs(args.out, summary, results)
    print(json.dumps({k: summary[k] for k in ("env", "method", "arch", "final_normalized_mean", "feedback_steps_mean",
                                              "wm_updates_per_step", "steps_per_second", "wall_seconds")}))
    print(f"wrote {args.out / 'summary.json'}, {args.out / 'curves.csv'}, {args.out / 'curves.png'}")
    return 0


def _world_model_init(path: Path | None, env: str, model, action_dim: int):
    """The --world-model to start from, read and checked against the run (None: start cold)."""
    if path is None:
        return None
    from studio.learners.world_model_io import load_world_model

    init = load_world_model(path)
    init.check(env=env, model=model, action_dim=action_dim)
    print(f"studio: the world model starts from {init.path} ({init.kind}, sha256 {init.sha256[:12]}); the policy from nothing",
          file=sys.stderr)
    return init


PRETRAIN_MODEL = flags.MODEL.only("arch", "wm_target", "lstm_actions", "precision", arch={
    "choices": ("full", "mless"), "help": "The network the world model is part of: full or mless."},
    lstm_actions={"extra": "it must match the run that starts from it"})
PRETRAIN_WORLD_MODEL = flags.WORLD_MODEL.only("updates_per_step", "loss_steps", updates_per_step={
    "default": 1.0, "help": "World-model iterations per exploration step (no teacher, no policy: the world model has "
                            "the learner to itself)."})


def _pretrain_parser(sub) -> None:
    p = sub.add_parser(
        "pretrain",
        help="train a world model alone on random exploration (no teacher), to start simulate or serve from",
        description=(
            "Train the world model (encoder, LSTM, decoder) on the agent's own exploration, with no teacher and no "
            "policy: smooth random pushes (--noise ou), held random actions (held) or a new random action every step "
            "(uniform). It trains with simulate's world-model trainer, --wm-updates-per-step iterations per step. At the "
            "end it prints the next-frame error on held-out episodes beside copying the frame, the mean frame and the "
            "untrained network, and writes one file (format studio-world-model-1) that `studio simulate --world-model "
            "FILE` and `studio serve --world-model FILE` start from; the policy always starts fresh. The same command "
            "gives the same file. An extension: the paper's world model starts from nothing."
        ),
        formatter_class=flags.HelpFormatter,
    )
    flags.add_group(p, flags.PRETRAIN)
    p.add_argument("--out", type=Path, default=None, help="the file to write; none given: world-models/ENV-sSEED.pt")
    flags.add_group(p, PRETRAIN_MODEL)
    flags.add_group(p, PRETRAIN_WORLD_MODEL)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_run_pretrain)


def _run_pretrain(args) -> int:
    import re

    from studio.config import PretrainConfig
    from studio.envs import make_env
    from studio.pretrain import describe, pretrain, save

    config = PretrainConfig(**flags.values(args, flags.PRETRAIN), model=flags.build(args, PRETRAIN_MODEL),
                            world_model=flags.build(args, PRETRAIN_WORLD_MODEL))
    make_env(config.env, episode_steps=config.episode_steps).close()  # fail fast on a bad env id
    out = args.out or Path("world-models") / f"{re.sub(r'[^A-Za-z0-9_.-]+', '_', config.env)}-s{config.seed}.pt"
    if out.is_dir():
        raise StudioError(f"--out {out} is a folder: give the file to write, e.g. {out / 'world-model.pt'}")
    _check_output_folder(out.parent)
    saved = pretrain(config, show_progress=not args.quiet)
    save(out, saved)
    print(describe(saved))
    print(json.dumps({"env": config.env, "steps": config.steps, "seed": config.seed, "wm_updates": saved["wm_updates"],
                      **saved["quality"]}))
    print(f"wrote {out}; start from it with `studio simulate --world-model {out}` or `studio serve --world-model {out}`")
    return 0


def _check_output_folder(out: Path) -> None:
    """Create ``out`` (or accept it) now, not after a long run."""
    if out.exists() and not out.is_dir():
        raise StudioError(f"--out {out} is a file; give a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".studio-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise StudioError(f"--out {out} is not writable: {exc.strerror}") from None


SERVE_MODEL = flags.MODEL.only("arch", "wm_target", "precision")
SERVE_WORLD_MODEL = flags.WORLD_MODEL.only("feature_refresh", "policy_share")
SERVE_LOCKSTEP_WORLD_MODEL = flags.WORLD_MODEL.only("updates_per_step", updates_per_step={
    "extra": "lockstep only: in real time the world model trains with whatever time the policy leaves"})
SERVE_GROUPS = (flags.SERVE, SERVE_MODEL, SERVE_WORLD_MODEL, flags.SERVE_AUTOMATION, SERVE_LOCKSTEP_WORLD_MODEL, flags.STAGES)


def _serve_parser(sub) -> None:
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
    p.add_argument("--host", default="127.0.0.1",
                   help="address the API listens on; anything but loopback needs --token (the browser UI stays on 127.0.0.1)")
    p.add_argument("--token", default=None,
                   help="a secret every API request and websocket must present (Authorization: Bearer TOKEN or ?token=TOKEN); "
                        "default: the STUDIO_TOKEN environment variable, if set")
    p.add_argument("--port", type=int, default=8080, help="port of the browser UI")
    p.add_argument("--api-port", type=int, default=8081, help="port of the API (the page's key channel)")
    p.add_argument("--world-model", type=Path, default=None, metavar="PATH",
                   help=WORLD_MODEL_HELP + "; session.json records it (world_model_init). Not with --resume or --study")
    p.add_argument("--resume", default=None, metavar="SESSION_ID",
                   help="continue a recorded session (crashed or closed) from its last checkpoint: its env, method, "
                        "seed and settings, its network, optimisers and buffers; the step count and curves go on")
    st = p.add_argument_group("user studies (see `studio study`)")
    st.add_argument("--study", default=None, metavar="NAME",
                    help="lead --participant through study NAME: consent, form, then per condition instructions, practice, "
                         "the timed session and NASA-TLX, then the preference, in the browser; a restart resumes at the "
                         "recorded step. With --no-browser-ui it is answered over the API (GET /api/study, POST /api/study/answer)")
    st.add_argument("--studies", type=Path, default=Path("studies"), help="the folder that holds the studies")
    st.add_argument("--pilot", action="store_true",
                    help="a dry run, kept apart from the participants: progress in studies/NAME/pilot/participants, sessions "
                         "in studies/NAME/pilot/sessions; status and report leave it out (report --pilot shows it). "
                         "Needed with --clock lockstep or --allow-scripted-teacher: a scripted teacher is no participant")
    auto = flags.add_group(p, flags.SERVE_AUTOMATION)
    auto.add_argument("--no-browser-ui", action="store_true", help="run only the API (no viser page on --port)")
    flags.add_group(auto, SERVE_LOCKSTEP_WORLD_MODEL)
    _add_stage_flags(p, "real time: NAME,NAME (default: all the env's declared stages, in order; 'none' for none), moved on "
                        "with the page's Next stage button; lockstep: NAME:STEPS,... as simulate (default none)")
    p.set_defaults(run=_run_serve)


def _run_serve(args) -> int:
    import re

    from studio.config import serve_config
    from studio.envs import make_env
    from studio.serve import is_loopback, serve

    token = args.token if args.token is not None else os.environ.get("STUDIO_TOKEN") or None
    if token is not None and not re.fullmatch(r"[A-Za-z0-9_.~-]{16,256}", token):
        raise StudioError("--token must be 16-256 of A-Z a-z 0-9 _ . ~ - (e.g. python -c 'import secrets; print(secrets.token_urlsafe(24))')")
    if not is_loopback(args.host) and token is None:
        raise StudioError(f"--host {args.host}: listening beyond this machine needs --token (or STUDIO_TOKEN), "
                          "e.g. --token $(python -c 'import secrets; print(secrets.token_urlsafe(24))')")
    for flag, port in (("--port", args.port), ("--api-port", args.api_port)):
        if not 1 <= port <= 65535:
            raise StudioError(f"{flag} must be in 1..65535, got {port}")
    if args.port == args.api_port:
        raise StudioError("--port and --api-port must differ")
    if args.participant is not None and not re.fullmatch(r"[A-Za-z0-9_-]{1,32}", args.participant):
        raise StudioError(f"--participant {args.participant!r}: use 1-32 letters, digits, '_' or '-' (a pseudonymous id, e.g. P03)")
    if args.world_model is not None and (args.resume is not None or args.study is not None):
        raise StudioError("--world-model starts a new session from a saved world model: a resumed session goes on with its "
                          "checkpoint's, and a study pins its sessions' settings in the study file; drop --world-model")
    if args.resume is not None:
        return _resume_serve(args, token)
    if args.study is not None:
        return _study_serve(args, token)
    if args.pilot:
        raise StudioError("--pilot marks a dry run of a study: use it with --study NAME --participant ID")
    env = make_env(args.env, episode_steps=args.episode_steps)  # fail fast on a bad env id
    action_dim = env.action_dim
    env.close()
    _check_output_folder(args.sessions)
    if args.clock != "lockstep" and (args.steps is not None):
        raise StudioError("--steps applies to --clock lockstep only (a real-time session runs until Ctrl-C)")
    if args.stages is None and args.clock == "realtime":  # a person teaches the env's stages in turn, if it has some
        from studio.envs.stages import declared_stages

        declared = declared_stages(env)
        args.stages = ",".join(s.name for s in declared) if declared else None
    if args.stages == "none":
        args.stages = None
    curriculum = _curriculum(args, steps=args.clock == "lockstep")
    own = {**flags.values(args, flags.SERVE), **flags.values(args, flags.SERVE_AUTOMATION)}
    own["sessions_dir"] = str(own["sessions_dir"])
    if own["steps"] is None and curriculum is not None:
        own["steps"] = curriculum.total_steps
    config = serve_config(**own, curriculum=curriculum, model=flags.build(args, SERVE_MODEL),
                          world_model=flags.build(args, SERVE_LOCKSTEP_WORLD_MODEL, flags.build(args, SERVE_WORLD_MODEL)))
    world_model_init = _world_model_init(args.world_model, config.env, config.model, action_dim)
    serve(config, host=args.host, port=args.port, api_port=args.api_port, token=token,
          browser_ui=not args.no_browser_ui and args.clock == "realtime", world_model_init=world_model_init)
    return 0


TEACH_TEACHER = dataclasses.replace(flags.TEACHER, title="simulated teacher (defaults: the task's, as studio simulate)")


def _teach_parser(sub) -> None:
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
    p.add_argument("--oracle", default=None,
                   help="pendulum, mountaincar, carracing or module:function(env) -> action in env units (default: the server's env)")
    p.add_argument("--seed", type=int, default=None, help="seed of the teacher's random draws (default: the session's seed, as simulate)")
    p.add_argument("--token", default=None, help="the server's --token (default: the STUDIO_TOKEN environment variable)")
    p.add_argument("--wait-seconds", type=float, default=60.0, help="give up after this long without reaching the server")
    p.add_argument("--follow", action="store_true",
                   help="after a session ends, teach the server's next one too (a study's phases); end when the server goes")
    flags.add_group(p, TEACH_TEACHER)
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(run=_run_teach)


def _run_teach(args) -> int:
    from studio.config import TeacherConfig, override
    from studio.teach import TeachOptions, teach

    if args.wait_seconds <= 0:
        raise StudioError(f"--wait-seconds must be > 0, got {args.wait_seconds}")
    overrides = {k: v for k, v in flags.values(args, TEACH_TEACHER).items() if v is not None}
    override(TeacherConfig(), **overrides)  # fail fast on bad values, before connecting
    token = args.token if args.token is not None else os.environ.get("STUDIO_TOKEN") or None
    return teach(TeachOptions(url=args.url, oracle=args.oracle, teacher=overrides, seed=args.seed, token=token,
                              wait_seconds=args.wait_seconds, quiet=args.quiet, follow=args.follow))


def _sessions_parser(sub) -> None:
    p = sub.add_parser(
        "sessions",
        help="list the recorded sessions (participant, env, method, steps, status)",
        description=("List the session folders under --sessions, oldest first. A session whose process died without "
                     "closing it shows as 'crashed' (its folder is complete up to its last second); one whose "
                     "session.json cannot be read shows as 'unreadable' with the reason."),
        formatter_class=flags.HelpFormatter,
    )
    p.add_argument("--sessions", type=Path, default=Path("sessions"), help="the folder that holds the session folders")
    p.add_argument("--json", action="store_true", help="print JSON (one list) instead of a table")
    p.set_defaults(run=_run_sessions)


def _run_sessions(args) -> int:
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
        table.append((row["id"], row.get("participant") or "-", row.get("env") or "", row.get("method") or "",
                      "" if row.get("steps") is None else str(row["steps"]),
                      row["status"] + (f" ({row['error']})" if row.get("error") else ""), when))
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]) - 1)]
    for r in table:
        print("  ".join(cell.ljust(width) for cell, width in zip(r, widths)) + "  " + r[-1])
    return 0


def _export_parser(sub) -> None:
    from studio.sessions.export import FORMATS

    p = sub.add_parser(
        "export",
        help="a recorded session as CSV or a Minari dataset",
        description=("Export one session. csv: OUT/steps.csv (one row per step: actions, feedback, teacher source, "
                     "reward, true state; no images) and OUT/episodes.csv. minari: a Minari dataset (hdf5, lossless "
                     "images) under OUT, loadable with minari.load_dataset(ID) once MINARI_DATASETS_PATH=OUT; "
                     "feedback, teacher source and predicted frames are in its infos. Crashed sessions export as far "
                     "as they were recorded."),
        formatter_class=flags.HelpFormatter,
    )
    p.add_argument("session", metavar="SESSION_ID", help="a folder name under --sessions (see `studio sessions`)")
    p.add_argument("--format", default="csv", choices=FORMATS)
    p.add_argument("--sessions", type=Path, default=Path("sessions"), help="the folder that holds the session folders")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: exports/SESSION_ID)")
    p.add_argument("--dataset-id", default=None, help="minari: the dataset id (default: studio/ENV/SESSION_ID-v0)")
    p.set_defaults(run=_run_export)


def _run_export(args) -> int:
    from studio.sessions.catalog import session_folder
    from studio.sessions.export import export_csv, export_minari

    folder = session_folder(args.sessions, args.session)
    out = args.out or Path("exports") / args.session
    _check_output_folder(out)
    if args.format == "csv":
        for path in export_csv(folder, out):
            print(f"wrote {path}")
        return 0
    dataset_id, path = export_minari(folder, out, args.dataset_id)
    print(f"wrote the Minari dataset {dataset_id} to {path}; load it with: "
          f"MINARI_DATASETS_PATH={out} python -c \"import minari; print(minari.load_dataset('{dataset_id}'))\"")
    return 0


def _changed(args, *dests: str) -> list[str]:
    """The serve flags among ``dests`` that the user set to something other than their default."""
    defaults = flags.defaults(*SERVE_GROUPS)
    return ["--" + dest.replace("_", "-") for dest in dests if getattr(args, dest) != defaults[dest]]


def _study_serve(args, token: str | None) -> int:
    from studio.config import serve_config
    from studio.serve import serve
    from studio.study.config import data_folder, load_study, pilot_sessions
    from studio.study.withdraw import read_withdrawals

    study = load_study(args.studies, args.study)
    if args.participant is None:
        raise StudioError(f"--study {args.study} needs --participant (one of {', '.join(study.participants)})")
    order = study.order(args.participant)  # a clear error for an unknown or malformed id
    chosen = _changed(args, "env", "method", "steps")
    if chosen:
        raise StudioError(f"--study takes the env, methods and durations from the study file: drop {', '.join(chosen)}")
    _refuse_unpinned(args, study)
    scripted = [flag for flag, on in (("--clock lockstep", args.clock == "lockstep"),
                                      ("--allow-scripted-teacher", args.allow_scripted_teacher)) if on]
    if scripted and not args.pilot:
        raise StudioError(f"{' and '.join(scripted)}: a scripted teacher is no participant; add --pilot, which keeps the run "
                          f"in {data_folder(args.studies, study.name, pilot=True)}, apart from the participants")
    if args.pilot:
        sessions = pilot_sessions(args.studies, study.name)
        if "sessions" in _typed_serve_options(args):
            raise StudioError(f"--pilot records its sessions in {sessions}, apart from the participants': drop --sessions")
    else:
        withdrawn = read_withdrawals(args.studies, study).get(args.participant)
        if withdrawn is not None:
            raise StudioError(f"{args.participant} withdrew from study {study.name} ({withdrawn.get('withdrawn_at_utc', '')}) and "
                              "their data was deleted: give a new person a new id (add one to the study file), or use --pilot for a dry run")
        sessions = args.sessions
    _check_output_folder(sessions)
    base = serve_config(env=study.env, method=order[0], sessions_dir=str(sessions), clock=args.clock,
                        allow_scripted_teacher=args.allow_scripted_teacher, answer_timeout=args.answer_timeout,
                        eval_every=args.eval_every, eval_episodes=args.eval_episodes)
    base = study.session_config(base, args.participant, order[0])  # what the study pins, whatever the flags' defaults
    serve(base, host=args.host, port=args.port, api_port=args.api_port, token=token, browser_ui=not args.no_browser_ui,
          study={"study": study, "participant": args.participant, "studies": args.studies, "pilot": args.pilot})
    return 0


def _typed_serve_options(args) -> set[str]:
    """The dests of the serve options typed on the command line (argparse fills in the others'
    defaults, so a typed default cannot be told from an untyped one by its value)."""
    sub = argparse.ArgumentParser().add_subparsers()
    _serve_parser(sub)
    parser = sub.choices["serve"]
    options = [a for a in parser._actions if a.option_strings]
    argv = getattr(args, "argv", None)
    if not argv or "serve" not in argv:  # not from main(): a value other than the default counts as typed
        return {a.dest for a in options if getattr(args, a.dest, a.default) != a.default}
    for action in options:
        action.default = argparse.SUPPRESS
    typed, _ = parser.parse_known_args(argv[argv.index("serve") + 1:])
    return {a.dest for a in options} & set(vars(typed))


def _refuse_unpinned(args, study) -> None:
    """A flag that contradicts what the study file pins (for this participant) is an error naming both."""
    from studio.study.config import PINNED_FLAGS, study_path

    typed, pinned = _typed_serve_options(args), study.pinned(args.participant)
    for dest, flag in PINNED_FLAGS.items():
        if dest in typed and getattr(args, dest) != pinned[dest]:
            whose = f" for {args.participant}" if dest == "seed" else ""
            how = f" (episode_seconds {study.episode_seconds:g} x hz {study.settings.hz:g})" if dest == "episode_steps" else ""
            raise StudioError(f"{flag} {getattr(args, dest)} contradicts study {study.name}, which pins {dest} = "
                              f"{pinned[dest]}{whose}{how} in {study_path(args.studies, study.name)}: drop {flag} (every "
                              "participant gets the pinned value), or change the study file before anyone takes part")


def _resume_serve(args, token: str | None) -> int:
    from studio.config import serve_config_from_dict
    from studio.serve import serve
    from studio.sessions.catalog import effective_status, read_metadata, session_folder

    chosen = _changed(args, "env", "method", "arch", "seed", "episode_steps", "clock", "precision", "feature_refresh",
                      "policy_share")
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
    serve(config, host=args.host, port=args.port, api_port=args.api_port, token=token,
          browser_ui=not args.no_browser_ui, resume=folder)
    return 0


def _study_parser(sub) -> None:
    from studio.config import ARCHS

    p = sub.add_parser(
        "study",
        help="set up and run a user study: participants, counterbalanced conditions, progress, withdrawals",
        description=("Set up, follow and manage user studies. Each study is a folder under --studies with its study.json, "
                     "its participants' progress (participants/), who withdrew (withdrawals.json) and pilot runs (pilot/)."),
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True
    init = actions.add_parser(
        "init", help="write a new study file",
        description=("Write studies/NAME/study.json: pseudonymous participant ids P01..PNN, a counterbalanced order of "
                     "the conditions for each (AB/BA alternating; a balanced Latin square for more), the consent text and "
                     "its version, the form fields, the NASA-TLX scales, and the settings every session is pinned to "
                     "(arch, precision, hz, world-model rate, feature refresh, policy share; a seed per participant): "
                     "`serve --study` takes them from the file and refuses flags that say otherwise. Edit it by hand "
                     "if you like (before anyone takes part): every load checks it."),
        formatter_class=flags.HelpFormatter,
    )
    init.add_argument("name", help="the study's name (1-64 of A-Z a-z 0-9 _ -)")
    init.add_argument("--participants", type=int, default=8, help="number of participants")
    init.add_argument("--conditions", default="dcoach,hg_dagger", help="comma-separated methods, one condition each")
    init.add_argument("--env", default="pendulum", help="the task every condition teaches")
    init.add_argument("--time-limit", type=float, default=500.0, help="seconds of teaching per condition (the paper: 500)")
    init.add_argument("--practice", type=float, default=60.0, help="seconds of practice before each condition")
    init.add_argument("--episode-seconds", type=float, default=20.0, help="episode length in seconds (the paper: 20)")
    init.add_argument("--arch", default="full", choices=ARCHS, help="the network every session uses (pinned)")
    init.add_argument("--hz", type=float, default=20.0, help="the control rate every session runs at (pinned)")
    init.add_argument("--seed", type=int, default=0, help="seed of the network and the episodes (pinned per participant)")
    init.add_argument("--seed-per-participant", action="store_true",
                      help="P01 gets --seed, P02 --seed + 1, ...; default: everyone the same seed, the same network and "
                           "episodes, so that participants differ only in their teaching")
    init.add_argument("--studies", type=Path, default=Path("studies"), help="the folder that holds the studies")
    init.set_defaults(run=_run_study_init)
    show = actions.add_parser("show", help="check a study file; print its settings, orders and the time per participant",
                              formatter_class=flags.HelpFormatter)
    show.add_argument("name")
    show.add_argument("--studies", type=Path, default=Path("studies"), help="the folder that holds the studies")
    show.set_defaults(run=_run_study_show)
    status = actions.add_parser(
        "status", help="each participant's phase, sessions, minutes taught and answers",
        description=("A table of the study's participants: the phase each reached (or not started, or withdrawn), the "
                     "sessions recorded, the minutes taught in them, and how many answers are in (naming the missing). "
                     "Pilot runs are left out; --pilot shows them instead."),
        formatter_class=flags.HelpFormatter)
    status.add_argument("name")
    status.add_argument("--studies", type=Path, default=Path("studies"), help="the folder that holds the studies")
    status.add_argument("--sessions", type=Path, default=Path("sessions"), help="the folder of the recorded sessions")
    status.add_argument("--pilot", action="store_true", help="show the pilot runs (studies/NAME/pilot) instead")
    status.set_defaults(run=_run_study_status)
    withdraw = actions.add_parser(
        "withdraw", help="delete a participant's sessions and answers on their request; keep only who and when",
        description=("Delete PARTICIPANT's progress file (consent, form, NASA-TLX and preference answers) and every session "
                     "recorded for them in this study, after a y/N confirmation. studies/NAME/withdrawals.json keeps the "
                     "pseudonymous id and the time, no data; status and the report show the withdrawal, and serve refuses "
                     "the id afterwards. Reports written before still hold the data: write them again."),
        formatter_class=flags.HelpFormatter)
    withdraw.add_argument("name")
    withdraw.add_argument("participant", metavar="PARTICIPANT", help="the pseudonymous id, e.g. P03")
    withdraw.add_argument("--yes", action="store_true", help="do not ask for confirmation")
    withdraw.add_argument("--studies", type=Path, default=Path("studies"), help="the folder that holds the studies")
    withdraw.add_argument("--sessions", type=Path, default=Path("sessions"), help="the folder of the recorded sessions")
    withdraw.set_defaults(run=_run_study_withdraw)


def _run_study_init(args) -> int:
    from studio.study.config import StudySettings, new_study, write_study

    conditions = tuple(c.strip() for c in args.conditions.split(",") if c.strip())
    if args.seed < 0:
        raise StudioError(f"--seed must be >= 0, got {args.seed}")
    study = new_study(args.name, participants=args.participants, conditions=conditions, env=args.env,
                      time_limit_s=args.time_limit, practice_s=args.practice, episode_seconds=args.episode_seconds,
                      settings=StudySettings(arch=args.arch, hz=args.hz), seed=args.seed,
                      seed_per_participant=args.seed_per_participant)
    path = write_study(args.studies, study)
    print(f"wrote {path}: {len(study.participants)} participants, conditions {', '.join(study.conditions)}, "
          f"{study.time_limit_s:g} s each after {study.practice_s:g} s of practice, on {study.env}; pinned: "
          f"{_pins(study)}")
    return 0


def _pins(study) -> str:
    s = study.settings
    seeds = sorted(set(study.seeds.values()))
    return (f"arch {s.arch}, precision {s.precision}, {s.hz:g} Hz, {study.episode_steps}-step episodes, "
            f"world model {'the learner budget' if s.wm_updates_per_step is None else f'{s.wm_updates_per_step:g} iterations/step'}, "
            f"feature refresh {s.feature_refresh}, policy share {s.policy_share:g}, "
            + (f"seed {seeds[0]} for everyone" if len(seeds) == 1 else "a seed per participant"))


def _run_study_show(args) -> int:
    from studio.study.config import STUDY_VERSION, load_study
    from studio.study.estimate import format_estimate

    study = load_study(args.studies, args.name)
    print(f"study {study.name}: {study.env}, conditions {', '.join(study.conditions)}, {study.time_limit_s:g} s each, "
          f"{study.practice_s:g} s practice, {study.episode_seconds:g} s episodes, consent version {study.consent_version}")
    print(f"pinned: {_pins(study)}")
    if study.version < STUDY_VERSION:
        print(f"  (a version-{study.version} file: it pins nothing itself, so it runs with the values above, serve's defaults "
              f"when it was written; to pin others, set \"version\": {STUDY_VERSION}, add \"settings\": "
              + json.dumps(dataclasses.asdict(study.settings)) + " and a \"seed\" to each participant)")
    for participant, order in study.participants.items():
        print(f"  {participant}  {' -> '.join(order)}  seed {study.seed(participant)}")
    print(format_estimate(study))
    return 0


def _run_study_status(args) -> int:
    from studio.study.config import load_study, pilot_sessions
    from studio.study.protocol import progress_path
    from studio.study.status import format_status, study_status

    study = load_study(args.studies, args.name)
    sessions = pilot_sessions(args.studies, study.name) if args.pilot else args.sessions
    rows = study_status(study, args.studies, sessions, pilot=args.pilot)
    pilot_runs = sum(progress_path(args.studies, study, pid, pilot=True).exists() for pid in study.participants)
    print(format_status(study, rows, pilot=args.pilot, pilot_runs=pilot_runs))
    return 0


def _run_study_withdraw(args) -> int:
    from studio.study.config import check_participant_id, load_study
    from studio.study.withdraw import plan_withdrawal, withdraw

    check_participant_id(args.participant)  # before anything else: the id is never made into a path unchecked
    study = load_study(args.studies, args.name)
    plan = plan_withdrawal(study, args.studies, args.sessions, args.participant)
    if plan.empty:
        if plan.withdrawn_before is not None:
            print(f"{args.participant} withdrew already ({plan.withdrawn_before.get('withdrawn_at_utc', '')}); nothing is left to delete")
            return 0
        raise StudioError(f"{args.participant} has no progress file and no sessions in {args.sessions}: nothing to withdraw "
                          "(a withdrawal is only recorded with the data it deletes)")
    print(f"withdrawing {args.participant} from study {study.name} deletes, for good:")
    print("\n".join(plan.describe()))
    if plan.unreadable:
        print(f"  (not deleted: {len(plan.unreadable)} session folder(s) whose session.json cannot be read, so whose they are "
              f"cannot be told: {', '.join(str(f) for f in plan.unreadable)}; check them by hand)")
    if not args.yes:
        try:
            answer = input("Delete these for good? [y/N] ")
        except EOFError:
            answer = ""
        if answer.strip().lower() not in ("y", "yes"):
            print("nothing was deleted")
            return 1
    record = withdraw(plan, study, args.studies)
    print(f"deleted {len(plan.sessions)} session(s) and the answers of {args.participant}; withdrawals.json records the "
          f"withdrawal ({record['withdrawn_at_utc']}). Reports written before still hold their data: write them again.")
    return 0


def _replay_parser(sub) -> None:
    p = sub.add_parser(
        "replay",
        help="scrub through a recorded session in the browser",
        description=("Serve a page (http://127.0.0.1:PORT) that replays one session: the network's input and the world "
                     "model's prediction at each step, the agent's and the executed action, the feedback and who gave it, "
                     "a feedback timeline and the return per episode, with a slider, play, and jumps between corrections. "
                     "Crashed sessions replay as far as they were recorded. Ctrl-C stops."),
        formatter_class=flags.HelpFormatter,
    )
    p.add_argument("session", metavar="SESSION_ID", help="a folder name under --sessions (see `studio sessions`)")
    p.add_argument("--sessions", type=Path, default=Path("sessions"), help="the folder that holds the session folders")
    p.add_argument("--port", type=int, default=8080, help="port of the page")
    p.add_argument("--open", action="store_true", help="also open the page in this machine's web browser")
    p.set_defaults(run=_run_replay)


def _run_replay(args) -> int:
    import signal
    import threading
    import webbrowser

    from studio.serve import check_port_free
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


def _report_parser(sub) -> None:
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
    p.add_argument("runs", nargs="*", type=Path, metavar="RUN_DIR",
                   help="folders written by `studio simulate --out`, or one folder written by `studio sweep --out` (its "
                        "configurations pooled over seeds, with bootstrap intervals and the paper's numbers; default --out SWEEP_DIR/report)")
    p.add_argument("--study", default=None, metavar="NAME",
                   help="report a user study instead: learning curves and success per condition, feedback, NASA-TLX, "
                        "preferences, tidy CSVs (see --studies, --sessions)")
    p.add_argument("--studies", type=Path, default=Path("studies"), help="with --study: the folder that holds the studies")
    p.add_argument("--sessions", type=Path, default=Path("sessions"), help="with --study: the folder of the recorded sessions")
    p.add_argument("--pilot", action="store_true",
                   help="with --study: report the pilot runs (studies/NAME/pilot, their sessions in pilot/sessions) instead, marked as such")
    p.add_argument("--out", type=Path, default=None, help="output folder (required, except for a sweep folder)")
    p.add_argument("--title", default=None, help="title of the plot and the table (default: the env and the number of runs)")
    p.add_argument("--normalize-to", type=Path, default=None, metavar="RUN_DIR",
                   help="the run whose final return scores 1 in the vs-reference column (e.g. the dagger/full run)")
    p.set_defaults(run=_run_report)


def _run_report(args) -> int:
    if args.study is None and len(args.runs) == 1 and (args.runs[0] / "sweep.json").is_file():
        return _run_sweep_report(args)
    from studio.report import load_runs, write_report

    if args.out is None:
        raise StudioError("give the output folder: --out FOLDER")
    if args.study is not None:
        return _run_study_report(args)
    if not args.runs:
        raise StudioError("give the simulate run folders to compare (RUN_DIR ...), or --study NAME")

    runs, reference = load_runs(args.runs, args.normalize_to)
    _check_output_folder(args.out)
    write_report(args.out, runs, reference=reference, title=args.title)
    print((args.out / "table.md").read_text(), end="")
    print(f"wrote {args.out / 'table.md'}, {args.out / 'table.csv'}, {args.out / 'report.json'}, {args.out / 'curves.png'}")
    return 0


def _run_sweep_report(args) -> int:
    from studio.sweep_report import write_sweep_report  # reads summary.json files: no torch

    if args.normalize_to is not None or args.title is not None:
        raise StudioError("a sweep report normalises to each env's dagger/full configuration and titles itself: drop --normalize-to and --title")
    if args.out is not None:
        _check_output_folder(args.out)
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
    _check_output_folder(args.out)
    sessions = pilot_sessions(args.studies, study.name) if args.pilot else args.sessions
    summary = write_study_report(study, args.studies, sessions, args.out, pilot=args.pilot)
    print((args.out / "report.md").read_text(), end="")
    print(f"wrote {args.out / 'report.md'}, curves.png, participants.png, success.png, tlx.png, episodes.csv, answers.csv, "
          "statistics.csv")
    for problem in summary["problems"]:
        print(f"studio: warning: {problem}", file=sys.stderr)
    return 0


def _eval_parser(sub) -> None:
    p = sub.add_parser(
        "eval",
        help="run a trained policy alone again (a simulate run's or a session's), optionally filmed",
        description=("Evaluate a trained policy as studio simulate evaluates: no teacher, no learning, a fresh memory at "
                     "each episode, on simulate's evaluation seeds. SOURCE is a simulate output folder (each seed's "
                     "network of its last evaluation, OUT/networks/seed-N.pt: with as many episodes as the run's "
                     "--eval-episodes it gives that evaluation's returns again), a session folder, or a session id "
                     "under --sessions (its last checkpoint). Prints one JSON object."),
        formatter_class=flags.HelpFormatter,
    )
    p.add_argument("source", metavar="RUN_OR_SESSION", help="a simulate --out folder, a session folder, or a session id")
    p.add_argument("--episodes", type=int, default=3, help="evaluation episodes (seeds 1000000, 1000001, ...)")
    p.add_argument("--seed", type=int, default=None, help="a simulate run's seed to evaluate (default: every seed)")
    p.add_argument("--video", type=Path, default=None, metavar="OUT.mp4",
                   help="write the scene of every episode to this mp4 (with several seeds: OUT-seedN.mp4)")
    p.add_argument("--sessions", type=Path, default=Path("sessions"), help="the folder that holds the session folders")
    p.set_defaults(run=_run_eval)


def _run_eval(args) -> int:
    from studio.evaluate import evaluate, load_policies, report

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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="studio",
        description="Teach an agent to control a system from camera frames by correcting it now and then "
        "(D-COACH with an LSTM world model, Perez-Dattari et al. 2020).",
    )
    from studio import __version__

    parser.add_argument("--version", action="version", version=f"studio {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _simulate_parser(sub)
    _pretrain_parser(sub)
    _sweep_parser(sub)
    _report_parser(sub)
    _serve_parser(sub)
    _teach_parser(sub)
    _sessions_parser(sub)
    _export_parser(sub)
    _study_parser(sub)
    _replay_parser(sub)
    _eval_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("XDG_RUNTIME_DIR", "/tmp")  # pygame warns without it on a headless machine
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # serve --study tells typed flags from defaults
    try:
        return args.run(args)
    except StudioError as exc:
        print(f"studio: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("studio: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
