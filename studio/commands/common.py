"""What several commands share: --sessions and --studies, the output-folder check, --stages and --world-model."""

from __future__ import annotations

import sys
from pathlib import Path

from studio.core import flags
from studio.core.errors import StudioError

WORLD_MODEL_HELP = (
    "start from a saved world model (encoder, LSTM, decoder; the policy starts fresh): a `studio pretrain` file, "
    "a simulate run's OUT/networks/seed-N.pt, or a served session's folder (its last checkpoint), made with "
    "this run's env and network settings. Default: from nothing, as the paper"
)


SESSIONS_HELP = "the folder that holds the session folders"
STUDIES_HELP = "the folder that holds the studies"


def add_sessions_flag(parser, help: str = SESSIONS_HELP) -> None:
    """--sessions: the folder of the recorded sessions (default sessions/; ``args.sessions``, a Path)."""
    parser.add_argument("--sessions", type=Path, default=Path("sessions"), help=help)


def add_studies_flag(parser, help: str = STUDIES_HELP) -> None:
    """--studies: the folder of the study folders (default studies/; ``args.studies``, a Path)."""
    parser.add_argument("--studies", type=Path, default=Path("studies"), help=help)


def check_output_folder(out: Path) -> None:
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


def add_stage_flags(p, stages_help: str) -> None:
    """--stages and its options, the same for simulate and serve (CurriculumConfig's fields)."""
    g = flags.add_group(p, flags.STAGES)
    g.add_argument("--stages", default=None, help=stages_help)


def curriculum_config(args, *, steps: bool):
    """The CurriculumConfig of --stages (None without it), checked against the env's declared stages."""
    from studio.envs import make_env
    from studio.envs.stages import declared_stages, parse_stages

    if args.stages is None:
        if any(getattr(args, dest) != default for dest, default in flags.defaults(flags.STAGES).items()):
            raise StudioError("--stage-keep, --stage-world-model and --stage-head-start apply with --stages only")
        return None
    env = make_env(args.env, episode_steps=args.episode_steps)
    try:
        plan = parse_stages(args.stages, declared_stages(env), steps=steps)
    finally:
        env.close()
    return flags.build(args, flags.STAGES, flags.STAGES.config(stages=plan))


def read_world_model_init(path: Path | None, env: str, model, action_dim: int):
    """The --world-model to start from, read and checked against the run (None: start cold)."""
    if path is None:
        return None
    from studio.runtime.world_model_io import load_world_model

    init = load_world_model(path)
    init.check(env=env, model=model, action_dim=action_dim)
    print(
        f"studio: the world model starts from {init.path} ({init.kind}, sha256 {init.sha256[:12]}); the policy from nothing",
        file=sys.stderr,
    )
    return init


LEARNER_COSTS_HELP = (
    "a JSON file of the learner's costs on your machine, written by `studio calibrate --out FILE` "
    "(a served session, a key held): the run spends the learner budget that "
    "`studio serve` gets there instead of the built-in table's (measured on a 2-core Intel machine)"
)


def read_learner_costs(path: Path | None):
    """The LearnerCosts in ``path`` (None: the built-in table), or a StudioError that says what is wrong."""
    import json

    from studio.learners.schedule import LearnerCosts, learner_costs_from

    if path is None:
        return LearnerCosts()
    try:
        values = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise StudioError(f"--learner-costs {path}: cannot be read ({exc.strerror or exc})") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise StudioError(f"--learner-costs {path}: not JSON ({exc})") from None
    try:
        return learner_costs_from(values)
    except StudioError as exc:
        raise StudioError(f"--learner-costs {path}: {exc}") from None
