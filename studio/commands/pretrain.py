"""`studio pretrain`: its flags (the configs' groups) and the run; the work itself is studio/runs/pretrain.py."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from studio.commands.common import check_output_folder
from studio.core import flags
from studio.core.errors import StudioError

# not per task: every flag has its default, and the task's own values of the rest (its tau, its recall)
# come from the base the config is built on
PRETRAIN_MODEL = dataclasses.replace(flags.MODEL, per_task=None).only(
    "arch",
    "wm_target",
    "lstm_actions",
    "precision",
    arch={"choices": ("full", "mless"), "help": "The network the world model is part of: full or mless."},
    lstm_actions={"extra": "it must match the run that starts from it"},
)
PRETRAIN_WORLD_MODEL = dataclasses.replace(flags.WORLD_MODEL, per_task=None).only(
    "updates_per_step",
    "loss_steps",
    updates_per_step={
        "default": 1.0,
        "help": "World-model iterations per exploration step (no teacher, no policy: the world model has the learner to itself).",
    },
)


def add_parser(sub) -> None:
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
    p.set_defaults(run=run)


def run(args) -> int:
    import re

    from studio.core.config import PretrainConfig, task_defaults
    from studio.envs import make_env
    from studio.model.files import save_world_model as save
    from studio.runs.pretrain import describe, pretrain

    defaults = task_defaults(args.env)
    config = PretrainConfig(
        **flags.values(args, flags.PRETRAIN),
        model=flags.build(args, PRETRAIN_MODEL, defaults.model),
        world_model=flags.build(args, PRETRAIN_WORLD_MODEL, defaults.world_model),
    )
    make_env(config.env, episode_steps=config.episode_steps).close()  # fail fast on a bad env id
    out = args.out or Path("world-models") / f"{re.sub(r'[^A-Za-z0-9_.-]+', '_', config.env)}-s{config.seed}.pt"
    if out.is_dir():
        raise StudioError(f"--out {out} is a folder: give the file to write, e.g. {out / 'world-model.pt'}")
    check_output_folder(out.parent)
    saved = pretrain(config, show_progress=not args.quiet)
    save(out, saved)
    print(describe(saved))
    print(
        json.dumps({"env": config.env, "steps": config.steps, "seed": config.seed, "wm_updates": saved["wm_updates"], **saved["quality"]})
    )
    print(f"wrote {out}; start from it with `studio simulate --world-model {out}` or `studio serve --world-model {out}`")
    return 0
