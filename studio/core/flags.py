"""Command-line flags built from the typed configs: a flag's help is its config field's docstring.

Python keeps no attribute docstrings at run time, so ``field_docs`` reads them from the class's
source with ``ast`` (once per class). A ``FlagGroup`` binds flags to the fields of one config
class; ``add_group`` adds them to a parser with their types (from the annotations), choices,
defaults and help, and ``build`` turns the parsed values back into the config::

    config class + its field docstrings ---add_group---> argparse flags (help, type, default)
    parsed args ---build(args, group, base)---> base with the flags given (or defaulted) replaced

Where a task has its own defaults (``studio.core.config.TASK_DEFAULTS``: the teacher, D-COACH and
imitation groups), a flag's value is None unless given, the task's config is the base, and the
help lists the defaults: "(default: 1000; pendulum 5000, carracing 2000)", the first for any other
env. ``given_only`` flags work the same way for a default decided later (simulate's --steps, from
--stages).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import textwrap
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from studio.core.config import override

FIELD = object()  # Flag.default: the field's own default


@dataclass(frozen=True)
class Flag:
    """One config field on the command line."""

    field: str
    """The field it sets, in its group's config class."""
    name: str | None = None
    """The flag; default --FIELD-NAME (underscores as dashes)."""
    dest: str | None = None
    """argparse's attribute; default the flag's name with underscores for dashes."""
    choices: tuple | None = None
    """The values it accepts (the config's constants, so that flag and check agree)."""
    default: Any = FIELD
    """The default used and shown; FIELD: the field's default."""
    given_only: bool = False
    """None unless given (a default decided later applies); the help still shows the field's default."""
    help: str | None = None
    """Replaces the field's docstring, where this command uses the field otherwise."""
    extra: str | None = None
    """Added after the docstring: what this command adds to the field."""
    type: Callable | None = None
    """Converts the text; default from the field's annotation (int, float; str as is)."""
    metavar: str | None = None
    """The value's name in the help; default argparse's."""
    onoff: bool = False
    """A bool field given as on/off (True is on)."""

    @property
    def flag(self) -> str:
        return self.name or "--" + self.field.replace("_", "-")

    @property
    def attribute(self) -> str:
        return self.dest or self.flag.lstrip("-").replace("-", "_")


@dataclass(frozen=True)
class FlagGroup:
    """Flags bound to the fields of one config class."""

    config: type
    """The frozen dataclass whose fields the flags set."""
    flags: tuple[Flag, ...]
    """The flags, in the order of the help."""
    title: str | None = None
    """The help's section title; None: among the command's own flags."""
    per_task: str | None = None
    """The ``TaskDefaults`` attribute holding this config per task (teacher, dcoach, imitation, model,
    world_model); every
    flag is then None unless given, and ``build`` starts from the task's config."""

    def only(self, *fields: str, title: str | None = None, **changes: dict) -> FlagGroup:
        """The group with these fields' flags only (in this order); ``changes``: field -> Flag fields to replace."""
        by_field = {f.field: f for f in self.flags}
        flags = tuple(dataclasses.replace(by_field[name], **changes.get(name, {})) for name in fields)
        return dataclasses.replace(self, flags=flags, title=title)

    def changed(self, **changes: dict) -> FlagGroup:
        """The group with some flags' settings replaced (field -> Flag fields)."""
        return self.only(*(f.field for f in self.flags), title=self.title, **changes)


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring of each field of ``cls`` (the string literal under it), whitespace collapsed;
    fields of its dataclass bases too."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass) or klass is object:
            continue
        body = ast.parse(textwrap.dedent(inspect.getsource(klass))).body[0].body
        for node, after in zip(body, body[1:]):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)
            ):
                docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def show(value: Any) -> str:
    """A default as the help writes it: 3e-4 rather than 0.0003, 0.6 rather than 0.6000."""
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, float):
        if value != 0 and abs(value) < 1e-3:
            mantissa, exponent = f"{value:.6e}".split("e")
            return f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"
        return f"{value:g}"
    return str(value)


def _field_default(cls: type, name: str) -> Any:
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def _converter(cls: type, name: str) -> Callable | None:
    hint = typing.get_type_hints(cls)[name]
    options = [t for t in typing.get_args(hint) if t is not type(None)] or [hint]  # X | None -> X
    kind = options[0]
    return kind if kind in (int, float) else None


def _default_text(group: FlagGroup, flag: Flag, default: Any) -> str:
    """' (default: X)', with each task's own value where it differs: '(default: X; pendulum Y)'."""
    if group.per_task is not None:
        from studio.core.config import TASK_DEFAULTS

        tasks = [
            f"{env} {show(getattr(getattr(task, group.per_task), flag.field))}"
            for env, task in TASK_DEFAULTS.items()
            if getattr(getattr(task, group.per_task), flag.field) != default
        ]
        shown = None if default is None and not tasks else show(default) + ("; " + ", ".join(tasks) if tasks else "")
    else:
        shown = None if default is None else show(default)
    return "" if shown is None else f" (default: {shown})"


def help_text(group: FlagGroup, flag: Flag) -> str:
    """The flag's help: the field's docstring (or the flag's own), the command's addition, the default."""
    text = flag.help if flag.help is not None else field_docs(group.config).get(flag.field, "")
    if flag.extra:
        text = f"{text.rstrip('.')}; {flag.extra}" if text else flag.extra
    default = _field_default(group.config, flag.field) if flag.default is FIELD else flag.default
    if isinstance(default, bool) and not flag.onoff:  # a switch: present or not
        default = None
    return (text.replace("``", "") + _default_text(group, flag, default)).replace("%", "%%")


def argparse_default(group: FlagGroup, flag: Flag) -> Any:
    """What argparse stores when the flag is not given."""
    if group.per_task is not None or flag.given_only:
        return None
    default = _field_default(group.config, flag.field) if flag.default is FIELD else flag.default
    if flag.onoff:
        return "on" if default else "off"
    if flag.type is not None and default is not None:
        return flag.type(default)
    return default


def add_group(parser: argparse.ArgumentParser, group: FlagGroup):
    """Add the group's flags to ``parser`` (in a section titled ``group.title``, if it has one);
    returns the section, for flags of the command's own."""
    target = parser.add_argument_group(group.title) if group.title else parser
    for flag in group.flags:
        kwargs: dict[str, Any] = {"dest": flag.attribute, "default": argparse_default(group, flag), "help": help_text(group, flag)}
        default = _field_default(group.config, flag.field)
        if isinstance(default, bool) and not flag.onoff:
            kwargs["action"] = "store_true"
        else:
            converter = flag.type or _converter(group.config, flag.field)
            if converter is not None:
                kwargs["type"] = converter
            choices = ("on", "off") if flag.onoff else flag.choices
            if choices is not None:
                kwargs["choices"] = choices
            if flag.metavar is not None:
                kwargs["metavar"] = flag.metavar
        target.add_argument(flag.flag, **kwargs)
    return target


def values(args: argparse.Namespace, group: FlagGroup) -> dict[str, Any]:
    """field -> the parsed value of each of the group's flags (None where a per-task flag was not given)."""
    out = {}
    for flag in group.flags:
        value = getattr(args, flag.attribute)
        out[flag.field] = (value == "on") if flag.onoff and value is not None else value
    return out


def build(args: argparse.Namespace, group: FlagGroup, base=None):
    """``base`` (default: the config class's defaults) with the group's parsed values; a None value keeps
    the base's (a per-task or later default)."""
    return override(base if base is not None else group.config(), **values(args, group))


def defaults(*groups: FlagGroup) -> dict[str, Any]:
    """argparse attribute -> its default, for the groups' flags (to tell the flags a user changed)."""
    return {flag.attribute: argparse_default(group, flag) for group in groups for flag in group.flags}


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """argparse's defaults formatter without "(default: None)" and "(default: False)", and without a
    second default where the help states its own (the flags built here state theirs)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "(default" in text or "%(default)" in text or any(action.default is v for v in (None, False, argparse.SUPPRESS)):
            return text
        return super()._get_help_string(action)


# -- studio's flag groups: the model, world-model, learning-rule and teacher flags that simulate,
# serve, pretrain and teach share (each command picks the ones it takes with FlagGroup.only)

from studio.core.config import (  # noqa: E402
    ACTOR_MEMORIES,
    ARCHS,
    CLOCKS,
    ENCODERS,
    ERROR_MODELS,
    IMITATION_LOSSES,
    IMITATION_OPTIMIZERS,
    LOOP_PRIORITIES,
    METHODS,
    NOISES,
    PRECISIONS,
    STAGE_HEAD_STARTS,
    STAGE_KEEPS,
    STAGE_WORLD_MODELS,
    WM_LOSSES,
    WM_SCHEDULES,
    WM_TARGETS,
    CurriculumConfig,
    DCoachConfig,
    ImitationConfig,
    ModelConfig,
    PretrainConfig,
    ServeConfig,
    SimulateConfig,
    TeacherConfig,
    WorldModelConfig,
)

MODEL = FlagGroup(
    ModelConfig,
    (
        Flag("arch", choices=ARCHS),
        Flag("wm_target", choices=WM_TARGETS),
        Flag("encoder", choices=ENCODERS),
        Flag("recall_steps"),
        Flag("actor_memory", choices=ACTOR_MEMORIES),
        Flag("lstm_actions", onoff=True),
        Flag("precision", choices=PRECISIONS),
    ),
    per_task="model",
)
WORLD_MODEL = FlagGroup(
    WorldModelConfig,
    (
        Flag("sequence_length", "--tau"),
        Flag("batch_sequences", "--wm-batch"),
        Flag("targets_per_sequence", "--wm-targets"),
        Flag("learning_rate", "--wm-lr"),
        Flag("recall_weight"),
        Flag("updates_per_step", "--wm-updates-per-step"),
        Flag("feature_refresh"),
        Flag("policy_share"),
        Flag("wm_floor"),
        Flag("rest_after"),
        Flag("schedule", "--wm-schedule", choices=WM_SCHEDULES),
        Flag("episode_end_iterations", "--wm-episode-end-iterations"),
        Flag("loss_steps", "--wm-loss", choices=WM_LOSSES),
        Flag("encoder_grad_steps", "--wm-encoder-grad-steps"),
    ),
    title="world model",
    per_task="world_model",
)
DCOACH = FlagGroup(
    DCoachConfig,
    (
        Flag("error_magnitude"),
        Flag("learning_rate", "--policy-lr"),
        Flag("buffer_capacity", "--feedback-buffer"),
        Flag("replay_batch"),
        Flag("replay_every"),
        Flag("adaptive_error", onoff=True),
        Flag("credit_steps"),
        Flag("reaction_steps"),
    ),
    title="D-COACH",
    per_task="dcoach",
)
IMITATION = FlagGroup(
    ImitationConfig,
    (
        Flag("optimizer", "--imitation-optimizer", choices=IMITATION_OPTIMIZERS),
        Flag("learning_rate", "--imitation-lr"),
        Flag("buffer_capacity", "--imitation-buffer"),
        Flag("batch", "--imitation-batch"),
        Flag("episode_end_iterations", "--imitation-iterations"),
        Flag("updates_per_step", "--imitation-updates-per-step"),
        Flag("loss", "--imitation-loss", choices=IMITATION_LOSSES),
        Flag("beta_decay"),
    ),
    title="HG-DAgger and DAgger",
    per_task="imitation",
)
TEACHER = FlagGroup(
    TeacherConfig,
    (
        Flag("alpha"),
        Flag("decay", "--lambda", dest="decay"),
        Flag("deadband"),
        Flag("error_prob"),
        Flag("error_model", choices=ERROR_MODELS),
        Flag("error_burst_steps"),
        Flag("error_until_step"),
        Flag("demo_noise"),
        Flag("delay"),
        Flag("takeover_threshold"),
        Flag("exact_labels", onoff=True),
    ),
    title="simulated teacher",
    per_task="teacher",
)
STAGES = FlagGroup(
    CurriculumConfig,
    (
        Flag("keep", "--stage-keep", choices=STAGE_KEEPS),
        Flag("world_model", "--stage-world-model", choices=STAGE_WORLD_MODELS),
        Flag("head_start", "--stage-head-start", choices=STAGE_HEAD_STARTS),
    ),
    title="stages (a curriculum, one part of the action at a time; docs/guides/custom-env.md)",
)
SIMULATE = FlagGroup(
    SimulateConfig,
    (
        Flag("env"),
        Flag("method", choices=METHODS),
        Flag("steps", given_only=True),
        Flag("eval_every"),
        Flag("eval_episodes"),
        Flag("workers"),
        Flag("oracle"),
        Flag("episode_steps"),
        Flag("actor_lag"),
    ),
)
SERVE = FlagGroup(
    ServeConfig,
    (
        Flag("env"),
        Flag("method", choices=METHODS),
        Flag("seed"),
        Flag("hz"),
        Flag("press_reaction"),
        Flag("loop_priority", choices=LOOP_PRIORITIES),
        Flag("episode_steps"),
        Flag("sessions_dir", "--sessions", type=Path),
        Flag("participant"),
    ),
)
SERVE_AUTOMATION = FlagGroup(
    ServeConfig,
    (
        Flag("clock", choices=CLOCKS),
        Flag("allow_scripted_teacher"),
        Flag("answer_timeout"),
        Flag("steps"),
        Flag("eval_every"),
        Flag("eval_episodes"),
    ),
    title="scripted teachers and automation (see `studio teach`)",
)
PRETRAIN = FlagGroup(
    PretrainConfig,
    (
        Flag("env"),
        Flag("steps"),
        Flag("seed"),
        Flag("noise", choices=NOISES),
        Flag("noise_scale"),
        Flag("noise_steps"),
        Flag("episode_steps"),
        Flag("eval_episodes"),
    ),
)
