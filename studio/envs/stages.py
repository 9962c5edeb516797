"""Stages: a curriculum that teaches a task one part of the action at a time.

An env declares its stages in ``metadata["stages"]``, in teaching order: ``Stage`` objects, or
dicts with the same fields (so a custom env need not import studio)::

    metadata = {"stages": [
        {"name": "orange", "taught": [0], "held": {1: -1.0}, "env_options": {"pears": False}},
        {"name": "pear", "taught": [1]},
    ]}

A run picks some of them with ``--stages`` (``orange:6000,pear:3000`` in simulate and lockstep:
steps per stage; names alone in a real-time session, where the teacher's "Next stage" button
moves on). While stage k runs:

    env         made with stage k's ``env_options`` (gym.make keywords); a switch ends the episode
                under way, and the next one starts in the new stage's env
    policy      one head per stage over its taught dims (``Network(heads=...)``); the action of
                each dim comes from the head of the stage that teaches it. A later stage's head
                starts at what its dims were executed at before (``Curriculum.head_starts``;
                ``CurriculumConfig.head_start``)
    held dims   ``held`` {dim: value} forced whatever the policy says; dims that only a later stage
                teaches are 0 until then (``Curriculum.apply``)
    teacher     corrects the taught dims only (``SimulatedTeacher.correct(taught=...)``; a person's
                keys of other dims do nothing)
    learner     trains stage k's head on the corrections of stage k; the heads of earlier stages
                are kept frozen or go on learning from their own stages' corrections
                (``CurriculumConfig.keep``); the world model is carried over or re-initialised
                (``CurriculumConfig.world_model``)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import numpy as np

from studio.core.errors import StudioError


@dataclasses.dataclass(frozen=True)
class Stage:
    """One stage of a task's curriculum.

    Args:
        name: a short name (letters, digits, ``_`` or ``-``), used in ``--stages`` and the records.
        taught: the action dimensions the teacher corrects, and this stage's policy head outputs.
        held: dimension -> the value (normalised, [-1, 1]) it is held at during this stage.
        env_options: keywords for ``gym.make`` while this stage runs (the env's constructor's).
        description: what the stage teaches, for the studio page.
    """

    name: str
    taught: tuple[int, ...]
    held: Mapping[int, float] = dataclasses.field(default_factory=dict)
    env_options: Mapping[str, object] = dataclasses.field(default_factory=dict)
    description: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "taught", tuple(int(d) for d in self.taught))
        object.__setattr__(self, "held", {int(d): float(v) for d, v in dict(self.held).items()})
        object.__setattr__(self, "env_options", dict(self.env_options))
        _require(
            bool(self.name) and all(c.isalnum() or c in "_-" for c in self.name),
            f"stage name {self.name!r}: use letters, digits, '_' or '-'",
        )
        _require(len(self.taught) >= 1, f"stage {self.name!r} teaches no action dimension")
        _require(len(set(self.taught)) == len(self.taught), f"stage {self.name!r} names a taught dimension twice")
        _require(not set(self.taught) & set(self.held), f"stage {self.name!r} both teaches and holds a dimension")
        _require(
            all(math.isfinite(v) and -1.0 <= v <= 1.0 for v in self.held.values()),
            f"stage {self.name!r}: held values must be in [-1, 1] (normalised action units)",
        )

    def record(self) -> dict:
        """The stage as plain JSON (session.json, summary.json)."""
        return {
            "name": self.name,
            "taught": list(self.taught),
            "held": {str(d): v for d, v in self.held.items()},
            "env_options": dict(self.env_options),
        }


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise StudioError(message)


def declared_stages(env) -> tuple[Stage, ...]:
    """The stages ``env`` (any gymnasium env or wrapper) declares in ``metadata["stages"]``; () if none.

    Raises:
        StudioError: a declaration that is not a list of stages over the env's action dims.
    """
    declared = (getattr(env, "metadata", None) or {}).get("stages") or ()
    try:
        stages = tuple(s if isinstance(s, Stage) else Stage(**s) for s in declared)
    except TypeError as exc:
        raise StudioError(f"metadata['stages'] must list Stage objects or dicts of their fields ({exc})") from None
    action_dim = int(np.prod(env.action_space.shape))
    for stage in stages:
        _require(
            all(0 <= d < action_dim for d in (*stage.taught, *stage.held)),
            f"stage {stage.name!r} names an action dimension the env does not have (it has {action_dim})",
        )
    _require(len({s.name for s in stages}) == len(stages), "metadata['stages'] names a stage twice")
    return stages


def parse_stages(text: str, declared: Sequence[Stage], *, steps: bool) -> tuple[tuple[str, int | None], ...]:
    """``--stages`` -> ((name, steps), ...): ``orange:6000,pear:3000`` with ``steps``, ``orange,pear`` without.

    Raises:
        StudioError: bad syntax, an unknown or repeated name, a task without stages.
    """
    names = [s.name for s in declared]
    if not names:
        raise StudioError(
            "--stages: this env declares no stages (an env declares them in metadata['stages']; see docs/guides/custom-env.md)"
        )
    form = "NAME:STEPS,NAME:STEPS" if steps else "NAME,NAME"
    plan = []
    for part in text.split(","):
        name, colon, count = part.strip().partition(":")
        if not name:
            raise StudioError(f"--stages {text!r}: an empty stage; write {form} (stages: {', '.join(names)})")
        if name not in names:
            raise StudioError(f"--stages: unknown stage {name!r}; this env's stages are {', '.join(names)}")
        if steps:
            if not colon or not count.strip().isdigit() or int(count) < 1:
                raise StudioError(
                    f"--stages {text!r}: give each stage's steps, a whole number >= 1, as {form} "
                    f"(e.g. {','.join(f'{n}:1000' for n in names)})"
                )
            plan.append((name, int(count)))
        else:
            if colon:
                raise StudioError(
                    f"--stages {text!r}: a real-time session moves on with the Next stage button; give the names only ({form})"
                )
            plan.append((name, None))
    if len({name for name, _ in plan}) != len(plan):
        raise StudioError(f"--stages {text!r} names a stage twice")
    return tuple(plan)


class Curriculum:
    """The stages a run goes through, and what each one means for actions and heads.

    Args:
        stages: the run's stages, in order (a subset of the env's declared ones).
        action_dim: the env's action dimensions.
    """

    def __init__(self, stages: Sequence[Stage], action_dim: int) -> None:
        self.stages = tuple(stages)
        self.action_dim = action_dim
        taught = [d for s in self.stages for d in s.taught]
        _require(len(set(taught)) == len(taught), "two of the chosen stages teach the same action dimension")

    @property
    def heads(self) -> tuple[tuple[int, ...], ...]:
        """The taught dims of each stage's policy head (``Network(heads=...)``)."""
        return tuple(s.taught for s in self.stages)

    @property
    def head_starts(self) -> tuple[tuple[float, ...] | None, ...]:
        """Per head, the values its dims start at (``Network(head_starts=...)``): for a later stage,
        what the stage before executed them at (its held value, else 0: ``apply``), so that the
        switch changes nothing the agent does until the teacher corrects it; None for the first."""
        return (None, *(tuple(before.held.get(d, 0.0) for d in stage.taught) for before, stage in zip(self.stages, self.stages[1:])))

    def taught(self, index: int) -> np.ndarray:
        """(A,) bool: the dims stage ``index`` teaches."""
        mask = np.zeros(self.action_dim, bool)
        mask[list(self.stages[index].taught)] = True
        return mask

    def info(self, index: int) -> dict:
        """Stage ``index`` for the page and /api/status: name, index, count, taught and held dims,
        description, and the next stage's name (None at the last)."""
        stage = self.stages[index]
        return {
            "name": stage.name,
            "index": index,
            "count": len(self.stages),
            "taught": list(stage.taught),
            "held": {str(d): v for d, v in stage.held.items()},
            "description": stage.description,
            "next": self.stages[index + 1].name if index + 1 < len(self.stages) else None,
        }

    def apply(self, action: np.ndarray, index: int) -> np.ndarray:
        """``action`` as stage ``index`` executes it: held dims at their values, dims only a later
        stage teaches at 0 (unless held); the dims of this and earlier stages as the policy gives them."""
        stage = self.stages[index]
        out = np.array(action, dtype=np.float32, copy=True)
        for later in self.stages[index + 1 :]:
            out[list(later.taught)] = 0.0
        for dim, value in stage.held.items():
            out[dim] = value
        return out


def mask_feedback(
    h: np.ndarray, action: np.ndarray | None, taught: np.ndarray, agent_action: np.ndarray
) -> tuple[np.ndarray, np.ndarray | None]:
    """A teacher's answer (D-COACH's h, a demonstrated action or None) restricted to a stage's taught
    dims: h 0 elsewhere, the demonstration the agent's own action elsewhere (its held values)."""
    h = np.where(taught, h, 0.0).astype(np.float32)
    return h, None if action is None else np.where(taught, action, agent_action).astype(np.float32)


def stage_heads(curriculum: Curriculum | None, config) -> tuple:
    """``Network``'s (heads, head_starts) for a run's curriculum and its CurriculumConfig: (None, None)
    without stages; the head starts per ``config.head_start``."""
    if curriculum is None:
        return None, None
    return curriculum.heads, curriculum.head_starts if config.head_start == "held" else None


def curriculum_for(env, plan: Sequence[tuple[str, int | None]]) -> Curriculum | None:
    """The Curriculum of ``plan`` (names from ``parse_stages``) over ``env``'s declared stages; None for ()."""
    if not plan:
        return None
    declared = {s.name: s for s in declared_stages(env)}
    missing = [name for name, _ in plan if name not in declared]
    _require(not missing, f"stages {missing} are not declared by this env (it declares {', '.join(declared) or 'none'})")
    return Curriculum([declared[name] for name, _ in plan], int(np.prod(env.action_space.shape)))


def all_stages(env: str, previous):
    """A new real-time session teaches all the stages its env declares (None for an env without),
    kept and carried over as the last session's were."""
    from studio.core.config import CurriculumConfig
    from studio.envs.tasks import make_env

    made = make_env(env)
    try:
        names = tuple((stage.name, None) for stage in declared_stages(made))
    finally:
        made.close()
    if not names:
        return None
    return dataclasses.replace(previous, stages=names) if previous is not None else CurriculumConfig(stages=names)
