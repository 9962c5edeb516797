"""A sweep's spec: the TOML file checked against SimulateConfig's fields, and the runs it plans
(one seed of one configuration each, named by a hash of its full config). ``studio.sweep``'s
docstring describes the file.

Stages (a curriculum: ``studio simulate --stages``) are ``curriculum.stages``, or ``stages`` for
short, in `studio simulate --stages`'s form (``"orange:6000,pear:3000"``), with their options
``curriculum.keep``, ``curriculum.world_model`` and ``curriculum.head_start`` (``--stage-keep``,
``--stage-world-model``, ``--stage-head-start``), in [base] or [grid]. A run with stages takes
their sum as its steps, as simulate does. A configuration without them has no ``curriculum`` in
its config's dict, so its run name is the one it had before stages could be swept."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import re
import tomllib
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from studio.core.config import CurriculumConfig, SimulateConfig, task_defaults
from studio.core.errors import StudioError

HASH_CHARS = 12
ALIASES = {"arch": "model.arch", "stages": "curriculum.stages"}  # short for their config fields (simulate's flag names)
STAGES = "curriculum.stages"
STAGES_FORM = 'NAME:STEPS,NAME:STEPS, as `studio simulate --stages` takes them (e.g. "orange:6000,pear:3000")'
OPTIONAL_TABLES = {"curriculum": CurriculumConfig}  # SimulateConfig fields that stay None unless the spec sets them
RESERVED = {
    "seeds": "seeds are a grid axis: put `seeds = N` (a count) or `seeds = [...]` under [grid]",
    "workers": "each run is one seed in one process: give the sweep's parallelism with --workers",
}


# -- the spec -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Setting:
    """One key of the spec: where it is in the TOML, which config field it sets, its value(s).

    Args:
        path: its TOML path, e.g. ``grid.teacher.error_prob`` (what error messages name).
        field: the SimulateConfig field path it sets, e.g. ``teacher.error_prob``.
        values: the values, checked and converted to the field's type (one for [base]).
    """

    path: str
    field: str
    values: tuple


@dataclass(frozen=True)
class Spec:
    """A checked sweep spec: [base] settings, the [grid] axes in file order, and the seeds."""

    path: Path
    text: str
    base: tuple[Setting, ...]
    grid: tuple[Setting, ...]
    seeds: tuple[int, ...]

    def base_values(self) -> dict[str, Any]:
        return {s.field: s.values[0] for s in self.base}

    def points(self) -> list[dict[str, Any]]:
        """Every configuration's grid values (field path -> value), the grid's product in file order."""
        fields = [axis.field for axis in self.grid]
        return [dict(zip(fields, combo)) for combo in itertools.product(*(axis.values for axis in self.grid))]


def _hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _nested_fields() -> dict[str, type]:
    """SimulateConfig's fields that are themselves config tables (model, teacher, ...)."""
    return {name: hint for name, hint in _hints(SimulateConfig).items() if dataclasses.is_dataclass(hint)}


def _tables() -> dict[str, type]:
    """The config tables a spec's keys can go into: the nested fields and the optional ones (curriculum)."""
    return {**_nested_fields(), **OPTIONAL_TABLES}


def _describe(hint) -> str:
    if typing.get_origin(hint) in (types.UnionType, typing.Union):
        return " or ".join(_describe(arg) for arg in typing.get_args(hint) if arg is not type(None))
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(hint, str(hint))


def _convert(value: Any, hint, path: str) -> Any:
    """``value`` as the field's type (an integer for a float field becomes a float, so that 0 and
    0.0 name the same run); a StudioError naming ``path`` if it is of the wrong type."""
    if typing.get_origin(hint) in (types.UnionType, typing.Union):  # TOML has no null: the value is the other type
        hint = next(arg for arg in typing.get_args(hint) if arg is not type(None))
    ok = {
        bool: isinstance(value, bool),
        int: isinstance(value, int) and not isinstance(value, bool),
        float: isinstance(value, (int, float)) and not isinstance(value, bool),
        str: isinstance(value, str),
    }.get(hint)
    if ok is None:
        raise StudioError(f"{path}: cannot be set from a sweep spec")
    if not ok:
        got = "a table" if isinstance(value, dict) else "a list" if isinstance(value, list) else f"{value!r}"
        raise StudioError(f"{path}: expected {_describe(hint)}, got {got}")
    return float(value) if hint is float else value


def _stage_plan(text: str) -> tuple[tuple[str, int], ...]:
    """``"orange:6000,pear:3000"`` -> ``(("orange", 6000), ("pear", 3000))``, its syntax checked (the
    names are checked against the env's declared stages in ``check_environments``)."""
    plan = []
    for part in text.split(","):
        name, colon, count = (piece.strip() for piece in part.partition(":"))
        if not name:
            raise StudioError(f"an empty stage in {text!r}; write {STAGES_FORM}")
        if not all(c.isalnum() or c in "_-" for c in name):
            raise StudioError(f"stage name {name!r} in {text!r}: use letters, digits, '_' or '-'")
        if not colon or not count:
            raise StudioError(f"stage {name!r} in {text!r} has no steps: give each stage's steps, as {STAGES_FORM}")
        if not re.fullmatch(r"[0-9]+", count) or int(count) < 1:
            raise StudioError(f"stage {name!r} in {text!r}: its steps must be a whole number >= 1, got {count!r}")
        plan.append((name, int(count)))
    names = [name for name, _ in plan]
    if twice := next((name for name in names if names.count(name) > 1), None):
        raise StudioError(f"{text!r} names the stage {twice!r} twice")
    return tuple(plan)


def _stages_value(value: Any, path: str) -> str:
    """A spec's stages, checked, in one spelling ("orange:6000,pear:3000"), so that the same stages
    written with spaces are the same run (and a grid cannot list them twice)."""
    if not isinstance(value, str):
        got = "a table" if isinstance(value, dict) else "a list" if isinstance(value, list) else f"{value!r}"
        several = " (to cross several, list them under [grid])" if isinstance(value, list) and path.startswith("base.") else ""
        raise StudioError(f"{path}: expected the stages as a string, {STAGES_FORM}; got {got}{several}")
    try:
        return ",".join(f"{name}:{steps}" for name, steps in _stage_plan(value))
    except StudioError as exc:
        raise StudioError(f"{path}: {exc}") from None


def _convert_field(field: str, value: Any, hint, path: str) -> Any:
    """``value`` for the config field ``field``: the stages as `studio simulate --stages` takes them, the rest by type."""
    return _stages_value(value, path) if field == STAGES else _convert(value, hint, path)


def _leaves(table: dict, where: str, cls=SimulateConfig, prefix: str = "") -> list[tuple[str, str, Any, Any]]:
    """(TOML path, config field path, raw value, field type) for every leaf of ``table``, checking
    that every key names a field of ``cls`` (dotted keys and sub-tables go into nested configs)."""
    hints = _hints(cls)
    nested = _tables() if cls is SimulateConfig else {}
    leaves = []
    for key, value in table.items():
        path = f"{where}.{key}"
        if cls is SimulateConfig and key in RESERVED and not (key == "seeds" and where == "grid"):
            raise StudioError(f"{path}: {RESERVED[key]}")
        name = ALIASES.get(key, key) if cls is SimulateConfig else key
        if "." in name:  # an alias into a nested table
            table_name, leaf = name.split(".", 1)
            leaves.append((path, name, value, _hints(nested[table_name])[leaf]))
            continue
        if name not in hints:
            known = ", ".join(sorted(set(hints) - set(RESERVED) | (set(ALIASES) if cls is SimulateConfig else set())))
            raise StudioError(f"{path}: unknown key; {cls.__name__} has {known}")
        if name in nested:
            if not isinstance(value, dict):
                raise StudioError(f"{path}: a table of {nested[name].__name__} settings (e.g. {path}.<field> = ...), got {value!r}")
            leaves += _leaves(value, path, nested[name], prefix=f"{name}.")
        else:
            leaves.append((path, prefix + name, value, hints[name]))
    return leaves


def _check_unique_fields(settings: list[Setting]) -> None:
    seen: dict[str, str] = {}
    for setting in settings:
        if setting.field in seen:
            raise StudioError(f"{setting.path}: sets {setting.field}, as {seen[setting.field]} does; set it in one place")
        seen[setting.field] = setting.path


def _base_settings(table: Any) -> list[Setting]:
    if not isinstance(table, dict):
        raise StudioError(f"base: expected a table ([base]), got {table!r}")
    return [Setting(path, field, (_convert_field(field, value, hint, path),)) for path, field, value, hint in _leaves(table, "base")]


def _grid_settings(table: dict) -> list[Setting]:
    settings = []
    for path, field, values, hint in _leaves(table, "grid"):
        if not isinstance(values, list):
            raise StudioError(
                f"{path}: a grid key takes a list of values (e.g. {path.split('.', 1)[1]} = [{json.dumps(values)}]), got {values!r}"
            )
        if not values:
            raise StudioError(f"{path}: an empty list: give at least one value (or move the key to [base])")
        converted = tuple(_convert_field(field, value, hint, f"{path}[{i}]") for i, value in enumerate(values))
        if len(set(map(repr, converted))) < len(converted):
            raise StudioError(f"{path}: a value is listed twice ({list(values)})")
        settings.append(Setting(path, field, converted))
    return settings


def _seeds(value: Any) -> tuple[int, ...]:
    path = "grid.seeds"
    if isinstance(value, bool) or not isinstance(value, (int, list)):
        raise StudioError(f"{path}: a count of seeds (seeds = 20: seeds 0..19) or a list of seeds, got {value!r}")
    if isinstance(value, int):
        if value < 1:
            raise StudioError(f"{path}: the count must be >= 1, got {value}")
        return tuple(range(value))
    if not value:
        raise StudioError(f"{path}: an empty list: give at least one seed")
    for i, seed in enumerate(value):
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise StudioError(f"{path}[{i}]: a seed is an integer >= 0, got {seed!r}")
    if len(set(value)) < len(value):
        raise StudioError(f"{path}: a seed is listed twice ({value})")
    return tuple(value)


def resolve(values: dict[str, Any], seed: int) -> SimulateConfig:
    """The SimulateConfig of one run: the env's task defaults, then ``values`` (field path -> value).

    The same config `studio simulate` builds from the same settings given as flags, for one seed
    (with stages, ``curriculum.stages`` in simulate's ``--stages`` form, and steps their sum unless given).
    """
    env = values.get("env", SimulateConfig.env)
    defaults = task_defaults(env)
    nested = {}
    for name, cls in _nested_fields().items():
        start = getattr(defaults, name) if hasattr(defaults, name) else cls()
        changes = {field.split(".", 1)[1]: v for field, v in values.items() if field.startswith(name + ".")}
        nested[name] = dataclasses.replace(start, **changes)
    top = {field: v for field, v in values.items() if "." not in field}
    curriculum = _curriculum(values)
    if curriculum is not None:
        top.setdefault("steps", curriculum.total_steps)  # as simulate: the stages' sum unless steps is given
        nested["curriculum"] = curriculum
    return SimulateConfig(**top, **nested, seeds=(seed,), workers=1)


def _curriculum(values: dict[str, Any]) -> CurriculumConfig | None:
    """The CurriculumConfig of ``values``' ``curriculum.*`` fields (None without any)."""
    options = {field.split(".", 1)[1]: v for field, v in values.items() if field.startswith("curriculum.")}
    if not options:
        return None
    text = options.pop("stages", None)
    if text is None:
        raise StudioError(f"curriculum.{next(iter(options))} is a stage option: it needs stages (curriculum.stages)")
    return CurriculumConfig(stages=_stage_plan(text), **options)


def _rejection(values: dict[str, Any]) -> str | None:
    try:
        resolve(values, seed=0)
    except StudioError as exc:
        return str(exc)
    return None


def _path_of(spec: Spec, field: str, point: dict[str, Any]) -> str:
    """Where in the spec a configuration's ``field`` comes from: its [base] key, or its grid item."""
    for axis in spec.grid:
        if axis.field == field and field in point:
            return f"{axis.path}[{axis.values.index(point[field])}]"
    return next(s.path for s in spec.base if s.field == field)


def _check_stages(spec: Spec) -> None:
    """In every configuration: stage options come with stages, and steps, where given, is the
    stages' sum (a run with stages takes it otherwise), named at their TOML paths."""
    if not any(s.field.startswith("curriculum.") for s in spec.base + spec.grid):
        return
    base = spec.base_values()
    for point in spec.points():
        values = {**base, **point}
        if STAGES not in values:
            option = next(field for field in values if field.startswith("curriculum."))
            raise StudioError(
                f"{_path_of(spec, option, point)}: a stage option, for runs with stages: give the stages too "
                f'(stages = "NAME:STEPS,..." in [base], or a list of them in [grid])'
            )
        total = sum(steps for _, steps in _stage_plan(values[STAGES]))
        if "steps" in values and values["steps"] != total:
            raise StudioError(
                f"{_path_of(spec, 'steps', point)}: {values['steps']} steps, but the stages {values[STAGES]} "
                f"({_path_of(spec, STAGES, point)}) add up to {total}: leave steps out (a run with stages takes "
                f"their sum) or make it {total}"
            )


def _check_values(spec: Spec) -> None:
    """Every value the config would reject, reported at its TOML path before anything runs."""
    base = spec.base_values()
    # stage options in [base] with the stages in [grid] are checked with the grid's first stages
    grid_stages = [axis.values[0] for axis in spec.grid if axis.field == STAGES]
    context = {STAGES: grid_stages[0]} if grid_stages and STAGES not in base else {}
    if (message := _rejection({**context, **base})) is not None:
        culprits = [s.path for s in spec.base if _rejection({**context, s.field: s.values[0]}) is not None]
        raise StudioError(f"{', '.join(culprits or [s.path for s in spec.base])}: rejected: {message}")
    for axis in spec.grid:
        for i, value in enumerate(axis.values):
            if (message := _rejection({**context, **base, axis.field: value})) is not None:
                raise StudioError(f"{axis.path}: {json.dumps(value)} (item {i + 1} of the list) is rejected: {message}")
    for point in spec.points():
        if (message := _rejection({**base, **point})) is not None:
            combination = ", ".join(f"{field} = {json.dumps(value)}" for field, value in point.items())
            raise StudioError(f"grid: the combination {combination} is rejected: {message}")


def parse_spec(text: str, path: Path) -> Spec:
    """A checked Spec from TOML text; a StudioError naming the bad field's TOML path otherwise."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudioError(f"{path}: not valid TOML: {exc}") from None
    try:
        unknown = sorted(set(data) - {"base", "grid"})
        if unknown:
            raise StudioError(f"{unknown[0]}: unknown table; a sweep spec has [base] and [grid]")
        if "grid" not in data:
            raise StudioError("grid: missing; give a [grid] table with at least `seeds = N`")
        grid = data["grid"]
        if not isinstance(grid, dict):
            raise StudioError(f"grid: expected a table ([grid]), got {grid!r}")
        if not grid:
            raise StudioError("grid: empty; give at least `seeds = N`")
        if "seeds" not in grid:
            raise StudioError("grid.seeds: missing; give a count (seeds = 20) or a list (seeds = [0, 3])")
        seeds = _seeds(grid["seeds"])
        base = _base_settings(data.get("base", {}))
        axes = _grid_settings({k: v for k, v in grid.items() if k != "seeds"})
        _check_unique_fields(base + axes)
        spec = Spec(path=path, text=text, base=tuple(base), grid=tuple(axes), seeds=seeds)
        _check_stages(spec)
        _check_values(spec)
    except StudioError as exc:
        raise StudioError(f"{path}: {exc}") from None
    return spec


def load_spec(path: Path) -> Spec:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise StudioError(f"cannot read the sweep spec {path}: {exc.strerror}") from None
    return parse_spec(text, Path(path))


# -- the runs -----------------------------------------------------------------------------------


def config_hash(values: dict) -> str:
    """A stable hash of a config's dict (``SimulateConfig.to_dict()``)."""
    blob = json.dumps(values, sort_keys=True, separators=(",", ":"), default=list)
    return hashlib.sha256(blob.encode()).hexdigest()[:HASH_CHARS]


@dataclass(frozen=True)
class PlannedRun:
    """One seed of one configuration.

    Args:
        name: its folder under OUT/runs: env, method, arch, seed and the hash of its full config.
        config: the resolved SimulateConfig (one seed, one worker).
        point: its grid values (field path -> value).
        configuration: the hash of its config without the seed: the runs that report averages.
    """

    name: str
    config: SimulateConfig
    point: dict
    configuration: str

    @property
    def seed(self) -> int:
        return self.config.seeds[0]


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "run"


def plan(spec: Spec) -> list[PlannedRun]:
    """Every run of the sweep, seed by seed (all configurations of seed 0 first), so that a sweep
    cut short has a few seeds of every configuration rather than every seed of a few."""
    base = spec.base_values()
    runs = []
    for seed in spec.seeds:
        for point in spec.points():
            config = resolve({**base, **point}, seed)
            values = config.to_dict()
            without_seed = {k: v for k, v in values.items() if k != "seeds"}
            name = _slug(f"{config.env}-{config.method}-{config.model.arch}-s{seed}") + "-" + config_hash(values)
            runs.append(PlannedRun(name=name, config=config, point=point, configuration=config_hash(without_seed)))
    return runs


def check_environments(spec: Spec, runs: list[PlannedRun]) -> None:
    """Make each distinct env once and check its oracle, as `studio simulate` does before running,
    and that the env declares the stages its runs name."""
    from studio.envs import make_env
    from studio.envs.stages import declared_stages
    from studio.teachers import check_oracle, load_oracle

    where = {s.field: s.path for s in spec.base + spec.grid}
    staged = {(run.config.env, run.config.episode_steps) for run in runs if run.config.curriculum is not None}
    stage_names: dict[tuple, list[str]] = {}
    seen = set()
    for run in runs:
        config = run.config
        key = (config.env, config.oracle, config.episode_steps)
        if key in seen:
            continue
        seen.add(key)
        env_path = where.get("env", "base.env (the default, pendulum)")
        try:
            env = make_env(config.env, episode_steps=config.episode_steps)
            try:
                check_oracle(load_oracle(config.oracle, config.env), env, config.oracle or config.env)
            finally:
                env.close()
        except StudioError as exc:
            path = where.get("oracle") if config.oracle else None
            raise StudioError(f"{spec.path}: {path or env_path}: {exc}") from None
        if (config.env, config.episode_steps) in staged and (config.env, config.episode_steps) not in stage_names:
            env = make_env(config.env, episode_steps=config.episode_steps)
            try:
                stage_names[config.env, config.episode_steps] = [stage.name for stage in declared_stages(env)]
            except StudioError as exc:
                raise StudioError(f"{spec.path}: {env_path}: {exc}") from None
            finally:
                env.close()
    for run in runs:
        config = run.config
        if config.curriculum is None:
            continue
        names = stage_names[config.env, config.episode_steps]
        unknown = [name for name, _ in config.curriculum.stages if name not in names]
        if not unknown:
            continue
        path = _path_of(spec, STAGES, run.point)
        if not names:
            problem = f"{config.env} declares no stages (an env declares them in metadata['stages']; see docs/guides/custom-env.md)"
        else:
            problem = f"unknown stage {unknown[0]!r}: {config.env}'s stages are {', '.join(names)}"
        raise StudioError(f"{spec.path}: {path}: {problem}")
