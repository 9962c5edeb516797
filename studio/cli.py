"""The `studio` command: one entry point, one subcommand per job.

Bad input (unknown env, wrong flag value) prints ``studio: error: ...`` and exits with code 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from studio.errors import StudioError


PRECISION_HELP = ("arithmetic of the learner's training passes: bf16 (bfloat16 autocast, about 1.5x faster where the CPU "
                  "has native bfloat16), fp32, or auto (bf16 where native, else fp32)")


def _simulate_parser(sub) -> None:
    from studio.config import ARCHS, METHODS, PRECISIONS, WM_SCHEDULES, ModelConfig, WorldModelConfig

    p = sub.add_parser(
        "simulate",
        help="train with a simulated teacher, headless; write curves and a summary",
        description=(
            "Train the agent from pixels with a simulated (oracle) teacher, as fast as the CPU allows, "
            "for several seeds. Every --eval-every steps the policy is evaluated alone on fixed "
            "evaluation seeds. Writes OUT/summary.json, OUT/curves.csv and OUT/curves.png."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--env", default="pendulum", help="pendulum, mountaincar, carracing, or any gymnasium id (module:EnvName-v0 too)")
    p.add_argument("--method", default="dcoach", choices=METHODS, help="learning rule: dcoach (relative corrections), hg_dagger (the teacher takes over), dagger (the teacher labels every step)")
    p.add_argument("--arch", default="full", choices=ARCHS, help="full LSTM world model, mless (memoryless) or dpl (no world-model training)")
    p.add_argument("--actor-memory", default="episode", choices=("episode", "window"),
                   help="episode: the actor's LSTM state runs from the episode start (the paper); window: recomputed over the last 10 steps, as in training")
    p.add_argument("--lstm-actions", default="on", choices=("on", "off"),
                   help="on: the LSTM reads the executed action (the paper); off: zeros in its place, an ablation "
                        "whose features cannot carry the agent's own past actions")
    p.add_argument("--precision", default=ModelConfig.precision, choices=PRECISIONS, help=PRECISION_HELP)
    p.add_argument("--actor-lag", type=int, default=0,
                   help="steps by which the agent's acting weights lag the learner's (studio serve's: 1 at the median, 2 at p90)")
    p.add_argument("--steps", type=int, default=7000, help="training steps per seed")
    p.add_argument("--seeds", type=int, default=5, help="number of seeds (first-seed, first-seed+1, ...)")
    p.add_argument("--first-seed", type=int, default=0, help="the first seed")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--eval-every", type=int, default=500, help="steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=3, help="episodes per evaluation")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (one torch thread each)")
    p.add_argument("--oracle", default=None, help="teacher's oracle: a task name or module:function(env) -> action in env units")
    p.add_argument("--episode-steps", type=int, default=None, help="episode length (default: the task's, 400 for pendulum and mountaincar)")
    wm = p.add_argument_group("world model")
    wm.add_argument("--wm-updates-per-step", type=float, default=None,
                    help="a fixed rate of world-model iterations per env step, policy updates free; default: studio serve's "
                         "real-time learner budget (studio/config.py LearnerCosts) less what the policy's updates cost")
    wm.add_argument("--feature-refresh", type=int, default=WorldModelConfig.feature_refresh,
                    help="recompute a stored correction's features once the world model has made more than this many "
                         "iterations since (0: after any change, as the paper)")
    wm.add_argument("--policy-share", type=float, default=WorldModelConfig.policy_share,
                    help="replay updates are declined while the policy has taken more than this share of the learner's recent time")
    wm.add_argument("--wm-schedule", default="continuous", choices=WM_SCHEDULES,
                    help="continuous (spread over steps) or episode_end (the reference: a burst after each episode)")
    wm.add_argument("--wm-episode-end-iterations", type=int, default=500, help="iterations per burst with --wm-schedule episode_end")
    wm.add_argument("--wm-loss", default="last", choices=("last", "all"), help="loss on the last step of each sequence, or all steps")
    dc = p.add_argument_group("D-COACH")
    dc.add_argument("--error-magnitude", type=float, default=None,
                    help="e: size of one correction in normalised action units (default per task: pendulum 0.5, else 1)")
    dc.add_argument("--policy-lr", type=float, default=None, help="SGD learning rate of the policy (default 0.003)")
    dc.add_argument("--feedback-buffer", type=int, default=None,
                    help="corrections kept for replay (default per task: pendulum 5000, else 1000)")
    dc.add_argument("--replay-batch", type=int, default=None, help="corrections per replay mini-batch (default 8)")
    dc.add_argument("--replay-every", type=int, default=None, help="b: one more replay mini-batch every b steps (default per task: pendulum 1, else 10)")
    im = p.add_argument_group("HG-DAgger and DAgger")
    im.add_argument("--imitation-optimizer", default=None, choices=("sgd", "adam"),
                    help="optimiser of the policy (default sgd, as D-COACH; the reference used adam at 5e-4)")
    im.add_argument("--imitation-lr", type=float, default=None, help="learning rate of the policy (default 0.003)")
    im.add_argument("--imitation-buffer", type=int, default=None,
                    help="labelled samples kept in the dataset D (default per task: 1000, carracing 2000)")
    im.add_argument("--imitation-batch", type=int, default=None, help="samples per mini-batch (default per task: pendulum 8, else 20)")
    im.add_argument("--imitation-iterations", type=int, default=None,
                    help="mini-batch updates after each episode (default per task: pendulum 500, mountaincar 300, carracing 1000)")
    im.add_argument("--imitation-updates-per-step", type=float, default=None,
                    help="mini-batch updates per step during episodes too (default 0: only at episode ends, as the reference)")
    im.add_argument("--imitation-loss", default=None, choices=("action", "preactivation"),
                    help="action: MSE on the tanh output (the paper's, default); preactivation: MSE before the tanh "
                         "against atanh of the label clipped to +-0.95 (no vanishing gradient when saturated)")
    im.add_argument("--beta-decay", type=float, default=None,
                    help="DAgger: the teacher's action is executed with probability exp(-beta_decay*t) (default: the task's lambda)")
    t = p.add_argument_group("simulated teacher")
    t.add_argument("--alpha", type=float, default=None, help="feedback probability at t=0 (default 0.6)")
    t.add_argument("--lambda", dest="decay", type=float, default=None,
                   help="decay of the probability alpha*exp(-lambda*t) (default per task: pendulum 3e-4, mountaincar 7e-4)")
    t.add_argument("--deadband", type=float, default=None, help="no feedback when |a_teacher - a_agent| <= deadband (default 0.1)")
    t.add_argument("--error-prob", type=float, default=None, help="probability that a feedback sign is flipped (default 0)")
    t.add_argument("--delay", type=int, default=None, help="reaction delay in steps (default 0; humans: 4-6 at 20 Hz)")
    t.add_argument("--takeover-threshold", type=float, default=None,
                   help="HG-DAgger: the teacher takes over where its action differs from the agent's by more than this (default 0.2)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_run_simulate)


def _run_simulate(args) -> int:
    from studio.config import ModelConfig, SimulateConfig, WorldModelConfig, override, task_defaults
    from studio.envs import make_env
    from studio.simulate import run, write_outputs
    from studio.teachers import check_oracle, load_oracle

    if args.seeds < 1:
        raise StudioError(f"--seeds must be >= 1, got {args.seeds}")
    defaults = task_defaults(args.env)
    config = SimulateConfig(
        env=args.env,
        method=args.method,
        steps=args.steps,
        seeds=tuple(range(args.first_seed, args.first_seed + args.seeds)),
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
        workers=args.workers,
        oracle=args.oracle,
        episode_steps=args.episode_steps,
        actor_lag=args.actor_lag,
        model=ModelConfig(arch=args.arch, actor_memory=args.actor_memory, lstm_actions=args.lstm_actions == "on",
                          precision=args.precision),
        world_model=WorldModelConfig(
            updates_per_step=args.wm_updates_per_step, schedule=args.wm_schedule,
            feature_refresh=args.feature_refresh, policy_share=args.policy_share,
            episode_end_iterations=args.wm_episode_end_iterations, loss_steps=args.wm_loss,
        ),
        dcoach=override(defaults.dcoach, error_magnitude=args.error_magnitude, learning_rate=args.policy_lr,
                        buffer_capacity=args.feedback_buffer, replay_batch=args.replay_batch,
                        replay_every=args.replay_every),
        imitation=override(defaults.imitation, optimizer=args.imitation_optimizer, learning_rate=args.imitation_lr, buffer_capacity=args.imitation_buffer,
                           batch=args.imitation_batch, episode_end_iterations=args.imitation_iterations,
                           updates_per_step=args.imitation_updates_per_step, loss=args.imitation_loss,
                           beta_decay=args.beta_decay),
        teacher=override(defaults.teacher, alpha=args.alpha, decay=args.decay, deadband=args.deadband,
                         error_prob=args.error_prob, delay=args.delay, takeover_threshold=args.takeover_threshold),
    )
    env = make_env(config.env, episode_steps=config.episode_steps)  # fail fast: bad env id, oracle or --out
    check_oracle(load_oracle(config.oracle, config.env), env, config.oracle or config.env)
    env.close()
    _check_output_folder(args.out)
    summary, results = run(config, show_progress=not args.quiet)
    write_outputs(args.out, summary, results)
    print(json.dumps({k: summary[k] for k in ("env", "method", "arch", "final_normalized_mean", "feedback_steps_mean",
                                              "wm_updates_per_step", "steps_per_second", "wall_seconds")}))
    print(f"wrote {args.out / 'summary.json'}, {args.out / 'curves.csv'}, {args.out / 'curves.png'}")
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


def _serve_parser(sub) -> None:
    from studio.config import ARCHS, CLOCKS, METHODS, PRECISIONS, ModelConfig, WorldModelConfig

    p = sub.add_parser(
        "serve",
        help="the teaching studio in the browser (http://127.0.0.1:8080)",
        description=(
            "Serve the teaching studio: the agent acts at 20 Hz from camera frames; you correct it with the "
            "arrow keys or the on-screen buttons (hold = keep correcting). The world model and the policy learn "
            "in a background thread. Every session is recorded under --sessions. Stop with Ctrl-C."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--env", default="pendulum", help="pendulum, mountaincar, carracing, or any gymnasium id")
    p.add_argument("--method", default="dcoach", choices=METHODS,
                   help="dcoach: keys push the action; hg_dagger: keys take over and drive; dagger: a scripted teacher "
                        "labels every step (--clock lockstep only)")
    p.add_argument("--arch", default="full", choices=ARCHS, help="network variant")
    p.add_argument("--precision", default=ModelConfig.precision, choices=PRECISIONS, help=PRECISION_HELP)
    p.add_argument("--feature-refresh", type=int, default=WorldModelConfig.feature_refresh,
                   help="recompute a stored correction's features once the world model has made more than this many iterations since")
    p.add_argument("--policy-share", type=float, default=WorldModelConfig.policy_share,
                   help="replay updates wait while the policy has taken more than this share of the learner's recent time")
    p.add_argument("--seed", type=int, default=0, help="seed of the network, the learners and the episodes")
    p.add_argument("--host", default="127.0.0.1",
                   help="address the API listens on; anything but loopback needs --token (the browser UI stays on 127.0.0.1)")
    p.add_argument("--token", default=None,
                   help="a secret every API request and websocket must present (Authorization: Bearer TOKEN or ?token=TOKEN); "
                        "default: the STUDIO_TOKEN environment variable, if set")
    p.add_argument("--port", type=int, default=8080, help="port of the browser UI")
    p.add_argument("--api-port", type=int, default=8081, help="port of the API (the page's key channel)")
    p.add_argument("--sessions", type=Path, default=Path("sessions"), help="folder that receives the session folders")
    p.add_argument("--participant", default=None, help="pseudonymous participant id recorded with the session")
    p.add_argument("--hz", type=float, default=20.0, help="control-loop rate")
    p.add_argument("--episode-steps", type=int, default=None, help="episode length (default: the task's)")
    p.add_argument("--resume", default=None, metavar="SESSION_ID",
                   help="continue a recorded session (crashed or closed) from its last checkpoint: its env, method, "
                        "seed and settings, its network, optimisers and buffers; the step count and curves go on")
    st = p.add_argument_group("user studies (see `studio study`)")
    st.add_argument("--study", default=None, metavar="NAME",
                    help="lead --participant through study NAME: consent, form, then per condition instructions, practice, "
                         "the timed session and NASA-TLX, then the preference, in the browser; a restart resumes at the "
                         "recorded step. With --no-browser-ui it is answered over the API (GET /api/study, POST /api/study/answer)")
    st.add_argument("--studies", type=Path, default=Path("studies"), help="the folder that holds the studies")
    auto = p.add_argument_group("scripted teachers and automation (see `studio teach`)")
    auto.add_argument("--clock", default="realtime", choices=CLOCKS,
                      help="realtime: a fixed --hz clock that never waits; lockstep: each step waits for the scripted teacher's "
                           "answer and learns exactly as `studio simulate` does, as fast as the CPU allows (implies --no-browser-ui)")
    auto.add_argument("--allow-scripted-teacher", action="store_true",
                      help="send the true state to /ws/teacher clients (an oracle needs it); never use it with a human teacher")
    auto.add_argument("--no-browser-ui", action="store_true", help="run only the API (no viser page on --port)")
    auto.add_argument("--answer-timeout", type=float, default=5.0,
                      help="lockstep: seconds a step waits for a connected teacher's answer before going on without one")
    auto.add_argument("--steps", type=int, default=None, help="lockstep: stop after this many steps (default: run until Ctrl-C)")
    auto.add_argument("--eval-every", type=int, default=500, help="lockstep: evaluate the policy alone every this many steps")
    auto.add_argument("--eval-episodes", type=int, default=3, help="lockstep: episodes per evaluation (the simulate seeds)")
    auto.add_argument("--wm-updates-per-step", type=float, default=None,
                      help="lockstep: a fixed rate of world-model iterations per step, as simulate's flag (default: simulate's "
                           "real-time budget; real time trains it with whatever the policy leaves)")
    p.set_defaults(run=_run_serve)


def _run_serve(args) -> int:
    import re

    from studio.config import ModelConfig, WorldModelConfig, serve_config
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
    if args.resume is not None:
        return _resume_serve(args, token)
    if args.study is not None:
        return _study_serve(args, token)
    make_env(args.env, episode_steps=args.episode_steps).close()  # fail fast on a bad env id
    _check_output_folder(args.sessions)
    if args.clock != "lockstep" and (args.steps is not None):
        raise StudioError("--steps applies to --clock lockstep only (a real-time session runs until Ctrl-C)")
    config = serve_config(env=args.env, method=args.method, seed=args.seed, hz=args.hz, episode_steps=args.episode_steps,
                          sessions_dir=str(args.sessions), participant=args.participant,
                          model=ModelConfig(arch=args.arch, precision=args.precision), clock=args.clock,
                          allow_scripted_teacher=args.allow_scripted_teacher, answer_timeout=args.answer_timeout,
                          steps=args.steps, eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                          world_model=WorldModelConfig(updates_per_step=args.wm_updates_per_step, feature_refresh=args.feature_refresh,
                                                       policy_share=args.policy_share))
    serve(config, host=args.host, port=args.port, api_port=args.api_port, token=token,
          browser_ui=not args.no_browser_ui and args.clock == "realtime")
    return 0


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
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--url", default="http://127.0.0.1:8081", help="the server's API address (studio serve --api-port)")
    p.add_argument("--oracle", default=None,
                   help="pendulum, mountaincar, carracing or module:function(env) -> action in env units (default: the server's env)")
    p.add_argument("--seed", type=int, default=None, help="seed of the teacher's random draws (default: the session's seed, as simulate)")
    p.add_argument("--token", default=None, help="the server's --token (default: the STUDIO_TOKEN environment variable)")
    p.add_argument("--wait-seconds", type=float, default=60.0, help="give up after this long without reaching the server")
    p.add_argument("--follow", action="store_true",
                   help="after a session ends, teach the server's next one too (a study's phases); end when the server goes")
    t = p.add_argument_group("simulated teacher (defaults: the task's, as studio simulate)")
    t.add_argument("--alpha", type=float, default=None, help="feedback probability at t=0")
    t.add_argument("--lambda", dest="decay", type=float, default=None, help="decay of the probability alpha*exp(-lambda*t)")
    t.add_argument("--deadband", type=float, default=None, help="no feedback when |a_teacher - a_agent| <= deadband")
    t.add_argument("--error-prob", type=float, default=None, help="probability that a feedback sign is flipped")
    t.add_argument("--delay", type=int, default=None, help="reaction delay in steps")
    t.add_argument("--takeover-threshold", type=float, default=None, help="HG-DAgger: take over above this action gap")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(run=_run_teach)


def _run_teach(args) -> int:
    from studio.teach import TeachOptions, teach

    if args.wait_seconds <= 0:
        raise StudioError(f"--wait-seconds must be > 0, got {args.wait_seconds}")
    overrides = {k: v for k, v in (("alpha", args.alpha), ("decay", args.decay), ("deadband", args.deadband),
                                   ("error_prob", args.error_prob), ("delay", args.delay),
                                   ("takeover_threshold", args.takeover_threshold)) if v is not None}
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
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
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
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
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


def _changed(args, **defaults) -> list[str]:
    """The flags among ``defaults`` (serve's own defaults) that the user set to something else."""
    return ["--" + name.replace("_", "-") for name, default in defaults.items() if getattr(args, name) != default]


def _study_serve(args, token: str | None) -> int:
    import dataclasses

    from studio.config import ModelConfig, WorldModelConfig, serve_config
    from studio.serve import serve
    from studio.study.config import load_study

    study = load_study(args.studies, args.study)
    if args.participant is None:
        raise StudioError(f"--study {args.study} needs --participant (one of {', '.join(study.participants)})")
    study.order(args.participant)  # a clear error for an unknown or malformed id
    chosen = _changed(args, env="pendulum", method="dcoach", episode_steps=None, steps=None)
    if chosen:
        raise StudioError(f"--study takes the env, methods and durations from the study file: drop {', '.join(chosen)}")
    _check_output_folder(args.sessions)
    base = serve_config(env=study.env, method=study.conditions[0], seed=args.seed, hz=args.hz, sessions_dir=str(args.sessions),
                        participant=args.participant, model=ModelConfig(arch=args.arch, precision=args.precision), clock=args.clock,
                        allow_scripted_teacher=args.allow_scripted_teacher, answer_timeout=args.answer_timeout,
                        eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                        world_model=WorldModelConfig(updates_per_step=args.wm_updates_per_step, feature_refresh=args.feature_refresh,
                                                       policy_share=args.policy_share))
    base = dataclasses.replace(base, steps=None)
    serve(base, host=args.host, port=args.port, api_port=args.api_port, token=token, browser_ui=not args.no_browser_ui,
          study={"study": study, "participant": args.participant, "studies": args.studies})
    return 0


def _resume_serve(args, token: str | None) -> int:
    import dataclasses

    from studio.config import ModelConfig, WorldModelConfig, serve_config_from_dict
    from studio.serve import serve
    from studio.sessions.catalog import effective_status, read_metadata, session_folder

    chosen = _changed(args, env="pendulum", method="dcoach", arch="full", seed=0, episode_steps=None, clock="realtime",
                      precision=ModelConfig.precision, feature_refresh=WorldModelConfig.feature_refresh,
                      policy_share=WorldModelConfig.policy_share)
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
    p = sub.add_parser(
        "study",
        help="set up a user study: participants, counterbalanced conditions, consent, questionnaires",
        description="Set up and check user studies. Each study is a folder under --studies with its study.json.",
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True
    init = actions.add_parser(
        "init", help="write a new study file",
        description=("Write studies/NAME/study.json: pseudonymous participant ids P01..PNN, a counterbalanced order of "
                     "the conditions for each (AB/BA alternating; a balanced Latin square for more), the consent text and "
                     "its version, the form fields and the NASA-TLX scales. Edit it by hand if you like: every load checks it."),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    init.add_argument("name", help="the study's name (1-64 of A-Z a-z 0-9 _ -)")
    init.add_argument("--participants", type=int, default=8, help="number of participants")
    init.add_argument("--conditions", default="dcoach,hg_dagger", help="comma-separated methods, one condition each")
    init.add_argument("--env", default="pendulum", help="the task every condition teaches")
    init.add_argument("--time-limit", type=float, default=500.0, help="seconds of teaching per condition (the paper: 500)")
    init.add_argument("--practice", type=float, default=60.0, help="seconds of practice before each condition")
    init.add_argument("--episode-seconds", type=float, default=20.0, help="episode length in seconds (the paper: 20)")
    init.add_argument("--studies", type=Path, default=Path("studies"), help="the folder that holds the studies")
    init.set_defaults(run=_run_study_init)
    show = actions.add_parser("show", help="check a study file and print its participants and orders",
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    show.add_argument("name")
    show.add_argument("--studies", type=Path, default=Path("studies"), help="the folder that holds the studies")
    show.set_defaults(run=_run_study_show)


def _run_study_init(args) -> int:
    from studio.study.config import new_study, write_study

    conditions = tuple(c.strip() for c in args.conditions.split(",") if c.strip())
    study = new_study(args.name, participants=args.participants, conditions=conditions, env=args.env,
                      time_limit_s=args.time_limit, practice_s=args.practice, episode_seconds=args.episode_seconds)
    path = write_study(args.studies, study)
    print(f"wrote {path}: {len(study.participants)} participants, conditions {', '.join(study.conditions)}, "
          f"{study.time_limit_s:g} s each after {study.practice_s:g} s of practice, on {study.env}")
    return 0


def _run_study_show(args) -> int:
    from studio.study.config import load_study

    study = load_study(args.studies, args.name)
    print(f"study {study.name}: {study.env}, conditions {', '.join(study.conditions)}, {study.time_limit_s:g} s each, "
          f"{study.practice_s:g} s practice, {study.episode_seconds:g} s episodes, consent version {study.consent_version}")
    for participant, order in study.participants.items():
        print(f"  {participant}  {' -> '.join(order)}")
    return 0


def _replay_parser(sub) -> None:
    p = sub.add_parser(
        "replay",
        help="scrub through a recorded session in the browser",
        description=("Serve a page (http://127.0.0.1:PORT) that replays one session: the network's input and the world "
                     "model's prediction at each step, the agent's and the executed action, the feedback and who gave it, "
                     "a feedback timeline and the return per episode, with a slider, play, and jumps between corrections. "
                     "Crashed sessions replay as far as they were recorded. Ctrl-C stops."),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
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

    from studio.serve import _check_port_free
    from studio.sessions.catalog import session_folder
    from studio.ui.replay import ReplayApp

    folder = session_folder(args.sessions, args.session)
    if not 1 <= args.port <= 65535:
        raise StudioError(f"--port must be in 1..65535, got {args.port}")
    _check_port_free("127.0.0.1", args.port, "--port")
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
            "it reports a user study instead: FOLDER/report.md, curves.png, success.png, tlx.png, episodes.csv, answers.csv."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("runs", nargs="*", type=Path, metavar="RUN_DIR", help="folders written by `studio simulate --out`")
    p.add_argument("--study", default=None, metavar="NAME",
                   help="report a user study instead: learning curves and success per condition, feedback, NASA-TLX, "
                        "preferences, tidy CSVs (see --studies, --sessions)")
    p.add_argument("--studies", type=Path, default=Path("studies"), help="with --study: the folder that holds the studies")
    p.add_argument("--sessions", type=Path, default=Path("sessions"), help="with --study: the folder of the recorded sessions")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--title", default=None, help="title of the plot and the table (default: the env and the number of runs)")
    p.add_argument("--normalize-to", type=Path, default=None, metavar="RUN_DIR",
                   help="the run whose final return scores 1 in the vs-reference column (e.g. the dagger/full run)")
    p.set_defaults(run=_run_report)


def _run_report(args) -> int:
    from studio.report import load_runs, write_report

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


def _run_study_report(args) -> int:
    from studio.study.config import load_study
    from studio.study.report import write_study_report

    if args.runs:
        raise StudioError("--study reports a study: drop the RUN_DIR arguments")
    study = load_study(args.studies, args.study)
    _check_output_folder(args.out)
    summary = write_study_report(study, args.studies, args.sessions, args.out)
    print((args.out / "report.md").read_text(), end="")
    print(f"wrote {args.out / 'report.md'}, curves.png, success.png, tlx.png, episodes.csv, answers.csv")
    for problem in summary["problems"]:
        print(f"studio: warning: {problem}", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="studio",
        description="Teach an agent to control a system from camera frames by correcting it now and then "
        "(D-COACH with an LSTM world model, Perez-Dattari et al. 2020).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _simulate_parser(sub)
    _report_parser(sub)
    _serve_parser(sub)
    _teach_parser(sub)
    _sessions_parser(sub)
    _export_parser(sub)
    _study_parser(sub)
    _replay_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("XDG_RUNTIME_DIR", "/tmp")  # pygame warns without it on a headless machine
    parser = build_parser()
    args = parser.parse_args(argv)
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
