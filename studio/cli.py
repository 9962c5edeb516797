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


WORLD_MODEL_HELP = ("start from a saved world model (encoder, LSTM, decoder; the policy starts fresh): a `studio pretrain` file, "
                    "a simulate run's OUT/networks/seed-N.pt, or a served session's folder (its last checkpoint), made with "
                    "this run's env and network settings. Default: from nothing, as the paper")
WM_TARGET_HELP = ("what the world model's decoder predicts: delta, the change from the current frame (it starts as "
                  "'nothing moves'), or frame, the next frame itself (the paper's network)")
PRECISION_HELP = ("arithmetic of the learner's training passes: bf16 (bfloat16 autocast, about 1.5x faster where the CPU "
                  "has native bfloat16), fp32, or auto (bf16 where native, else fp32)")


def _simulate_parser(sub) -> None:
    from studio.config import ARCHS, METHODS, PRECISIONS, WM_SCHEDULES, ModelConfig, WorldModelConfig, WM_TARGETS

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
    p.add_argument("--wm-target", default=ModelConfig.wm_target, choices=WM_TARGETS, help=WM_TARGET_HELP)
    p.add_argument("--actor-memory", default="episode", choices=("episode", "window"),
                   help="episode: the actor's LSTM state runs from the episode start (the paper); window: recomputed over the last 10 steps, as in training")
    p.add_argument("--lstm-actions", default="on", choices=("on", "off"),
                   help="on: the LSTM reads the executed action (the paper); off: zeros in its place, an ablation "
                        "whose features cannot carry the agent's own past actions")
    p.add_argument("--precision", default=ModelConfig.precision, choices=PRECISIONS, help=PRECISION_HELP)
    p.add_argument("--actor-lag", type=int, default=0,
                   help="steps by which the agent's acting weights lag the learner's (studio serve's: 1 at the median, 2 at p90)")
    p.add_argument("--steps", type=int, default=None, help="training steps per seed (default 7000; with --stages their sum)")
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
    wm.add_argument("--world-model", type=Path, default=None, metavar="PATH",
                    help=WORLD_MODEL_HELP + "; summary.json records it (world_model_init)")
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
    _add_mistake_flags(t)
    t.add_argument("--delay", type=int, default=None, help="reaction delay in steps (default 0; humans: 4-6 at 20 Hz)")
    t.add_argument("--takeover-threshold", type=float, default=None,
                   help="HG-DAgger: the teacher takes over where its action differs from the agent's by more than this (default 0.2)")
    _add_stage_flags(p, "NAME:STEPS,...: teach the env's declared stages in turn for that many steps each "
                        "(e.g. conveyor: orange:6000,pear:3000); summary.json reports each stage's end")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_run_simulate)


def _add_stage_flags(p, stages_help: str) -> None:
    """--stages and its two options, the same for simulate and serve (CurriculumConfig's fields)."""
    from studio.config import STAGE_KEEPS, STAGE_WORLD_MODELS

    g = p.add_argument_group("stages (a curriculum, one part of the action at a time; docs/custom-env.md)")
    g.add_argument("--stages", default=None, help=stages_help)
    g.add_argument("--stage-keep", default="frozen", choices=STAGE_KEEPS,
                   help="the policy heads of finished stages: frozen, or learning (each goes on fitting its own stage's corrections)")
    g.add_argument("--stage-world-model", default="carry", choices=STAGE_WORLD_MODELS,
                   help="at a stage switch, carry the world model over (the paper) or reset it and its optimiser (a comparison)")


def _curriculum(args, *, steps: bool):
    """The CurriculumConfig of --stages (None without it), checked against the env's declared stages."""
    from studio.config import CurriculumConfig
    from studio.envs import make_env
    from studio.envs.stages import declared_stages, parse_stages

    if args.stages is None:
        if args.stage_keep != "frozen" or args.stage_world_model != "carry":
            raise StudioError("--stage-keep and --stage-world-model apply with --stages only")
        return None
    env = make_env(args.env, episode_steps=args.episode_steps)
    try:
        plan = parse_stages(args.stages, declared_stages(env), steps=steps)
    finally:
        env.close()
    return CurriculumConfig(stages=plan, keep=args.stage_keep, world_model=args.stage_world_model)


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
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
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
    from studio.config import ModelConfig, SimulateConfig, WorldModelConfig, override, task_defaults
    from studio.envs import make_env
    from studio.simulate import run, write_outputs
    from studio.teachers import check_oracle, load_oracle

    if args.seeds < 1:
        raise StudioError(f"--seeds must be >= 1, got {args.seeds}")
    defaults = task_defaults(args.env)
    curriculum = _curriculum(args, steps=True)
    steps = args.steps if args.steps is not None else curriculum.total_steps if curriculum is not None else 7000
    config = SimulateConfig(
        env=args.env,
        method=args.method,
        steps=steps,
        curriculum=curriculum,
        seeds=tuple(range(args.first_seed, args.first_seed + args.seeds)),
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
        workers=args.workers,
        oracle=args.oracle,
        episode_steps=args.episode_steps,
        actor_lag=args.actor_lag,
        model=ModelConfig(arch=args.arch, actor_memory=args.actor_memory, lstm_actions=args.lstm_actions == "on",
                          wm_target=args.wm_target, precision=args.precision),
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
                         delay=args.delay, takeover_threshold=args.takeover_threshold, **_mistake_values(args)),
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


def _pretrain_parser(sub) -> None:
    from studio.config import PRECISIONS, ModelConfig, WorldModelConfig, WM_TARGETS
    from studio.pretrain import NOISES, PretrainConfig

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
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--env", default="pendulum", help="pendulum, mountaincar, carracing, or any gymnasium id (module:EnvName-v0 too)")
    p.add_argument("--steps", type=int, default=PretrainConfig.steps, help="exploration steps")
    p.add_argument("--seed", type=int, default=PretrainConfig.seed, help="seed of the network, the exploration and the sampling")
    p.add_argument("--out", type=Path, default=None, help="the file to write; none given: world-models/ENV-sSEED.pt")
    p.add_argument("--noise", default=PretrainConfig.noise, choices=NOISES,
                   help="ou: Ornstein-Uhlenbeck pushes that last about --noise-steps steps; held: a uniform random action "
                        "held for a random number of steps (mean --noise-steps); uniform: a new one every step (explores little)")
    p.add_argument("--noise-scale", type=float, default=PretrainConfig.noise_scale,
                   help="spread of the actions in normalised units (ou: its standard deviation; held, uniform: the range +-scale)")
    p.add_argument("--noise-steps", type=float, default=PretrainConfig.noise_steps,
                   help="how many steps an action lasts (ou: the correlation time; held: the mean hold)")
    p.add_argument("--episode-steps", type=int, default=None, help="episode length (default: the task's)")
    p.add_argument("--eval-episodes", type=int, default=PretrainConfig.eval_episodes,
                   help="held-out episodes (simulate's evaluation env seeds) for the prediction quality")
    p.add_argument("--arch", default="full", choices=("full", "mless"), help="the network the world model is part of")
    p.add_argument("--wm-target", default=ModelConfig.wm_target, choices=WM_TARGETS, help=WM_TARGET_HELP)
    p.add_argument("--lstm-actions", default="on", choices=("on", "off"),
                   help="on: the LSTM reads the executed action (the paper); off: zeros (must match the run that starts from it)")
    p.add_argument("--precision", default=ModelConfig.precision, choices=PRECISIONS, help=PRECISION_HELP)
    p.add_argument("--wm-updates-per-step", type=float, default=1.0, help="world-model iterations per exploration step")
    p.add_argument("--wm-loss", default=WorldModelConfig.loss_steps, choices=("last", "all"),
                   help="loss on the last step of each sequence, or all steps")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_run_pretrain)


def _run_pretrain(args) -> int:
    import re

    from studio.config import ModelConfig, WorldModelConfig
    from studio.envs import make_env
    from studio.pretrain import PretrainConfig, describe, pretrain, save

    config = PretrainConfig(
        env=args.env, steps=args.steps, seed=args.seed, noise=args.noise, noise_scale=args.noise_scale,
        noise_steps=args.noise_steps, episode_steps=args.episode_steps, eval_episodes=args.eval_episodes,
        model=ModelConfig(arch=args.arch, lstm_actions=args.lstm_actions == "on", wm_target=args.wm_target,
                          precision=args.precision),
        world_model=WorldModelConfig(updates_per_step=args.wm_updates_per_step, loss_steps=args.wm_loss),
    )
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


def _add_mistake_flags(group) -> None:
    """The teacher's mistakes, the same flags for simulate and teach (TeacherConfig's fields)."""
    from studio.config import ERROR_MODELS

    group.add_argument("--error-prob", type=float, default=None,
                       help="fraction of answers that are mistakes: D-COACH's sign flips, HG-DAgger's demonstration is "
                            "mirrored about the agent's action, DAgger's about 0 (default 0)")
    group.add_argument("--error-model", default=None, choices=ERROR_MODELS,
                       help="step: each answer errs independently (default); burst: mistakes come in runs of mean length "
                            "--error-burst-steps, the same long-run fraction")
    group.add_argument("--error-burst-steps", type=float, default=None,
                       help="burst model: mean length of a run of mistakes in steps (default 20: 1 s at 20 Hz)")
    group.add_argument("--error-until-step", type=int, default=None,
                       help="mistakes only before this step: a teacher who stops erring (default: all along)")
    group.add_argument("--demo-noise", type=float, default=None,
                       help="HG-DAgger, DAgger: Gaussian noise sigma on demonstrated actions, normalised units (default 0)")


def _mistake_values(args) -> dict:
    return {"error_prob": args.error_prob, "error_model": args.error_model, "error_burst_steps": args.error_burst_steps,
            "error_until_step": args.error_until_step, "demo_noise": args.demo_noise}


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
    from studio.config import ARCHS, CLOCKS, METHODS, PRECISIONS, ModelConfig, WorldModelConfig, WM_TARGETS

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
    p.add_argument("--wm-target", default=ModelConfig.wm_target, choices=WM_TARGETS, help=WM_TARGET_HELP)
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
    _add_stage_flags(p, "real time: NAME,NAME (default: all the env's declared stages, in order; 'none' for none), moved on "
                        "with the page's Next stage button; lockstep: NAME:STEPS,... as simulate (default none)")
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
    config = serve_config(env=args.env, method=args.method, seed=args.seed, hz=args.hz, episode_steps=args.episode_steps,
                          curriculum=curriculum,
                          sessions_dir=str(args.sessions), participant=args.participant,
                          model=ModelConfig(arch=args.arch, wm_target=args.wm_target, precision=args.precision), clock=args.clock,
                          allow_scripted_teacher=args.allow_scripted_teacher, answer_timeout=args.answer_timeout,
                          steps=args.steps if args.steps is not None or curriculum is None else curriculum.total_steps,
                          eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                          world_model=WorldModelConfig(updates_per_step=args.wm_updates_per_step, feature_refresh=args.feature_refresh,
                                                       policy_share=args.policy_share))
    world_model_init = _world_model_init(args.world_model, config.env, config.model, action_dim)
    serve(config, host=args.host, port=args.port, api_port=args.api_port, token=token,
          browser_ui=not args.no_browser_ui and args.clock == "realtime", world_model_init=world_model_init)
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
    _add_mistake_flags(t)
    t.add_argument("--delay", type=int, default=None, help="reaction delay in steps")
    t.add_argument("--takeover-threshold", type=float, default=None, help="HG-DAgger: take over above this action gap")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(run=_run_teach)


def _run_teach(args) -> int:
    from studio.config import TeacherConfig, override
    from studio.teach import TeachOptions, teach

    if args.wait_seconds <= 0:
        raise StudioError(f"--wait-seconds must be > 0, got {args.wait_seconds}")
    overrides = {k: v for k, v in (("alpha", args.alpha), ("decay", args.decay), ("deadband", args.deadband),
                                   ("delay", args.delay), ("takeover_threshold", args.takeover_threshold),
                                   *_mistake_values(args).items()) if v is not None}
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
    from studio.config import serve_config
    from studio.serve import serve
    from studio.study.config import data_folder, load_study, pilot_sessions
    from studio.study.withdraw import read_withdrawals

    study = load_study(args.studies, args.study)
    if args.participant is None:
        raise StudioError(f"--study {args.study} needs --participant (one of {', '.join(study.participants)})")
    order = study.order(args.participant)  # a clear error for an unknown or malformed id
    chosen = _changed(args, env="pendulum", method="dcoach", steps=None)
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
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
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
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    show.add_argument("name")
    show.add_argument("--studies", type=Path, default=Path("studies"), help="the folder that holds the studies")
    show.set_defaults(run=_run_study_show)
    status = actions.add_parser(
        "status", help="each participant's phase, sessions, minutes taught and answers",
        description=("A table of the study's participants: the phase each reached (or not started, or withdrawn), the "
                     "sessions recorded, the minutes taught in them, and how many answers are in (naming the missing). "
                     "Pilot runs are left out; --pilot shows them instead."),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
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
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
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
    import dataclasses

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
            "it reports a user study instead: FOLDER/report.md, curves.png, success.png, tlx.png, episodes.csv, answers.csv. "
            "Given one folder written by `studio sweep --out`, it reports the sweep (default --out SWEEP_DIR/report): per "
            "configuration the seeds pooled, 95 % bootstrap intervals, one curves_ENV.png per env, and table.md with the "
            "paper's numbers beside ours."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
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
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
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
