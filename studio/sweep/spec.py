"""A sweep's spec: the TOML file checked against SimulateConfig's fields, and the runs it plans
(one seed of one configuration each, named by a hash of its full config). ``studio.sweep``'s
docstring describes the file."""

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

from studio.core.config import SimulateConfig, task_defaults
from studio.core.errors import StudioError

HASH_CHARS = 12
ALIASES = {"arch": "model.arch"}  # the paper's third axis, short for its config field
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


def _leaves(table: dict, where: str, cls=SimulateConfig, prefix: str = "") -> list[tuple[str, str, Any, Any]]:
    """(TOML path, config field path, raw value, field type) for every leaf of ``table``, checking
    that every key names a field of ``cls`` (dotted keys and sub-tables go into nested configs)."""
    hints = _hints(cls)
    nested = _nested_fields() if cls is SimulateConfig else {}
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
    return [Setting(path, field, (_convert(value, hint, path),)) for path, field, value, hint in _leaves(table, "base")]


def _grid_settings(table: dict) -> list[Setting]:
    settings = []
    for path, field, values, hint in _leaves(table, "grid"):
        if not isinstance(values, list):
            raise StudioError(
                f"{path}: a grid key takes a list of values (e.g. {path.split('.', 1)[1]} = [{json.dumps(values)}]), got {values!r}"
            )
        if not values:
            raise StudioError(f"{path}: an empty list: give at least one value (or move the key to [base])")
        converted = tuple(_convert(value, hint, f"{path}[{i}]") for i, value in enumerate(values))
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

    The same config `studio simulate` builds from the same settings given as flags, for one seed.
    """
    env = values.get("env", SimulateConfig.env)
    defaults = task_defaults(env)
    nested = {}
    for name, cls in _nested_fields().items():
        start = getattr(defaults, name) if hasattr(defaults, name) else cls()
        changes = {field.split(".", 1)[1]: v for field, v in values.items() if field.startswith(name + ".")}
        nested[name] = dataclasses.replace(start, **changes)
    top = {field: v for field, v in values.items() if "." not in field}
    return SimulateConfig(**top, **nested, seeds=(seed,), workers=1)


def _rejection(values: dict[str, Any]) -> str | None:
    try:
        resolve(values, seed=0)
    except StudioError as exc:
        return str(exc)
    return None


def _check_values(spec: Spec) -> None:
    """Every value the config would reject, reported at its TOML path before anything runs."""
    base = spec.base_values()
    if (message := _rejection(base)) is not None:
        culprits = [s.path for s in spec.base if _rejection({s.field: s.values[0]}) is not None]
        raise StudioError(f"{', '.join(culprits or [s.path for s in spec.base])}: rejected: {message}")
    for axis in spec.grid:
        for i, value in enumerate(axis.values):
            if (message := _rejection({**base, axis.field: value})) is not None:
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
    """Make each distinct env once and check its oracle, as `studio simulate` does before running."""
    from studio.envs import make_env
    from studio.teachers import check_oracle, load_oracle

    where = {s.field: s.path for s in spec.base + spec.grid}
    seen = set()
    for run in runs:
        config = run.config
        key = (config.env, config.oracle, config.episode_steps)
        if key in seen:
            continue
        seen.add(key)
        try:
            env = make_env(config.env, episode_steps=config.episode_steps)
            try:
                check_oracle(load_oracle(config.oracle, config.env), env, config.oracle or config.env)
            finally:
                env.close()
        except StudioError as exc:
            path = where.get("oracle") if config.oracle else None
            path = path or where.get("env", "base.env (the default, pendulum)")
            raise StudioError(f"{spec.path}: {path}: {exc}") from None
