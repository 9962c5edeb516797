"""`studio simulate`: its flags (the configs' groups) and the run; the work itself is studio/runs/simulate.py."""

from __future__ import annotations

import json
from pathlib import Path

from studio.commands.common import (
    LEARNER_COSTS_HELP,
    WORLD_MODEL_HELP,
    add_stage_flags,
    check_output_folder,
    curriculum_config,
    read_learner_costs,
    read_world_model_init,
)
from studio.core import flags
from studio.core.errors import StudioError


def add_parser(sub) -> None:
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
    wm.add_argument(
        "--world-model", type=Path, default=None, metavar="PATH", help=WORLD_MODEL_HELP + "; summary.json records it (world_model_init)"
    )
    wm.add_argument(
        "--learner-costs", type=Path, default=None, metavar="FILE", help=LEARNER_COSTS_HELP + "; summary.json records them (config.costs)"
    )
    flags.add_group(p, flags.DCOACH)
    flags.add_group(p, flags.IMITATION)
    flags.add_group(p, flags.TEACHER)
    add_stage_flags(
        p,
        "NAME:STEPS,...: teach the env's declared stages in turn for that many steps each "
        "(e.g. conveyor: orange:6000,pear:3000); summary.json reports each stage's end",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def run(args) -> int:
    from studio.core.config import SimulateConfig, task_defaults
    from studio.envs import make_env
    from studio.runs.simulate import run as run_seeds
    from studio.runs.simulate import write_outputs
    from studio.teachers import check_oracle, load_oracle

    if args.seeds < 1:
        raise StudioError(f"--seeds must be >= 1, got {args.seeds}")
    defaults = task_defaults(args.env)
    curriculum = curriculum_config(args, steps=True)
    top = flags.values(args, flags.SIMULATE)
    if top["steps"] is None:
        top["steps"] = curriculum.total_steps if curriculum is not None else SimulateConfig.steps
    config = SimulateConfig(
        **top,
        curriculum=curriculum,
        seeds=tuple(range(args.first_seed, args.first_seed + args.seeds)),
        model=flags.build(args, flags.MODEL, defaults.model),
        world_model=flags.build(args, flags.WORLD_MODEL, defaults.world_model),
        dcoach=flags.build(args, flags.DCOACH, defaults.dcoach),
        imitation=flags.build(args, flags.IMITATION, defaults.imitation),
        teacher=flags.build(args, flags.TEACHER, defaults.teacher),
        costs=read_learner_costs(args.learner_costs),
    )
    env = make_env(config.env, episode_steps=config.episode_steps)  # fail fast: bad env id, oracle, world model or --out
    try:
        check_oracle(load_oracle(config.oracle, config.env), env, config.oracle or config.env)
        world_model_init = read_world_model_init(args.world_model, config.env, config.model, env.action_dim)
    finally:
        env.close()
    check_output_folder(args.out)
    summary, results = run_seeds(config, show_progress=not args.quiet, world_model_init=world_model_init)
    write_outputs(args.out, summary, results)
    print(
        json.dumps(
            {
                k: summary[k]
                for k in (
                    "env",
                    "method",
                    "arch",
                    "final_normalized_mean",
                    "feedback_steps_mean",
                    "wm_updates_per_step",
                    "steps_per_second",
                    "wall_seconds",
                )
            }
        )
    )
    print(f"wrote {args.out / 'summary.json'}, {args.out / 'curves.csv'}, {args.out / 'curves.png'}")
    return 0
