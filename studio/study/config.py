"""The study file: what a user study is, written by `studio study init`, editable by hand, and
checked on every load with messages that say which field is wrong and how to fix it.

    studies/NAME/study.json
      name, version, env, conditions (methods), time_limit_s, practice_s, episode_seconds,
      settings {arch, precision, hz, wm_updates_per_step, feature_refresh, policy_share, wm_floor, credit_steps,
                reaction_steps, press_reaction, rest_after},
      consent {version, text}, form [{id, label, type: choice|text, options}],
      tlx [the six NASA-TLX scales], participants [{id: P01, order: [condition, ...], seed: 0}]

The study file pins every setting that changes what a participant meets (the network, the control
rate and so the episode length in steps, the seed of the network and the episodes, the world
model's budget), so that `serve --study` cannot give two participants different settings: it takes
them from here and refuses a flag that says otherwise. Version-1 files (written before the pins)
still load: they pin the values serve used then (``StudySettings()``'s literals, seed 0), which is
what every participant of such a study got unless the experimenter typed other flags.

Participants are pseudonymous: an id P01..PNN is their only key; the file holds no personal data
and can be shared. Orders are counterbalanced: with two conditions AB and BA alternate (evenly
for an even count); with more, rows of a balanced Latin square (Williams design; each condition
in each position equally often and, for an even number of conditions, each one following each
other once).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

from studio.core.config import ARCHS, PRECISIONS, ServeConfig, WorldModelConfig
from studio.core.errors import StudioError
from studio.core.methods import PERSON_METHODS

STUDY_VERSION = 2
VERSIONS = (1, 2)  # 1: before the settings and the seeds were pinned (loads with StudySettings() and seed 0)
STUDY_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
PARTICIPANT_ID = re.compile(r"^P[0-9]{2,3}$")
FIELD_ID = re.compile(r"^[a-z][a-z0-9_]{0,39}$")
FIELD_TYPES = ("choice", "text")

CONSENT_VERSION = "1.0"
CONSENT_TEXT = (
    "You are invited to take part in a study on teaching a computer program to control a simulated system. "
    "You will correct the program with the arrow keys while it learns, twice, with two ways of teaching, for a few "
    "minutes each, and answer short questionnaires. We record what you press, what the program does, and your "
    "answers, under a pseudonymous id (no name, no e-mail). You may stop at any time without giving a reason; "
    "what was recorded until then is kept unless you ask the experimenter to delete it. Press 'I agree' to take part."
)
DEFAULT_FORM = (
    {
        "id": "age_range",
        "label": "Age range",
        "type": "choice",
        "options": ["18-24", "25-34", "35-44", "45-54", "55-64", "65+", "prefer not to say"],
    },
    {"id": "handedness", "label": "Handedness", "type": "choice", "options": ["right", "left", "both", "prefer not to say"]},
    {"id": "video_games", "label": "Experience with video games", "type": "choice", "options": ["none", "a little", "some", "a lot"]},
    {"id": "robots", "label": "Experience with robots", "type": "choice", "options": ["none", "a little", "some", "a lot"]},
    {
        "id": "machine_learning",
        "label": "Experience with machine learning",
        "type": "choice",
        "options": ["none", "a little", "some", "a lot"],
    },
)
# NASA-TLX: six scales, 0-100 in steps of 5 (Hart & Staveland 1988), low and high anchors
TLX_SCALES = (
    {"id": "mental", "label": "Mental demand: how mentally demanding was the task?", "low": "very low", "high": "very high"},
    {"id": "physical", "label": "Physical demand: how physically demanding was the task?", "low": "very low", "high": "very high"},
    {"id": "temporal", "label": "Temporal demand: how hurried or rushed was the pace of the task?", "low": "very low", "high": "very high"},
    {
        "id": "performance",
        "label": "Performance: how successful were you in accomplishing what you were asked to do?",
        "low": "perfect",
        "high": "failure",
    },
    {
        "id": "effort",
        "label": "Effort: how hard did you have to work to accomplish your level of performance?",
        "low": "very low",
        "high": "very high",
    },
    {
        "id": "frustration",
        "label": "Frustration: how insecure, discouraged, irritated, stressed and annoyed were you?",
        "low": "very low",
        "high": "very high",
    },
)


@dataclasses.dataclass(frozen=True)
class StudySettings:
    """The serve settings every session of a study runs with. The defaults are literals (serve's
    defaults when version-1 study files were written), not references to ServeConfig, so that a
    later change of serve's defaults cannot change what an old study runs with."""

    arch: str = "full"
    precision: str = "auto"
    hz: float = 20.0
    wm_updates_per_step: float | None = None  # lockstep's fixed world-model rate; None: the learner budget
    feature_refresh: int = 20
    policy_share: float = 0.6
    wm_floor: float = 0.0  # the world model's floor came later: a file without it runs without one
    credit_steps: int = 1  # D-COACH's and BD-COACH's credit window and reaction shift came later too:
    reaction_steps: int = 0  # a file without them runs with the paper's pairing
    press_reaction: float = 0.0  # how late a participant's press is taken to be: a file without it, on time
    rest_after: int = 0  # steps of quiet after which learning rests: a file without it never rests


@dataclasses.dataclass(frozen=True)
class StudyPlan:
    """What `studio study init` is asked for; ``new_study`` makes the study of it (its flags:
    studio/commands/study.py)."""

    participants: int = 8
    """Number of participants, pseudonymous ids P01..PNN (1-999)."""
    conditions: str = "dcoach,hg_dagger"
    """The methods compared, comma-separated, one condition each (dcoach, hg_dagger); every participant
    teaches with each of them, in a counterbalanced order."""
    env: str = "pendulum"
    """The task every condition teaches."""
    time_limit_s: float = 500.0
    """Seconds of teaching per condition (the paper: 500)."""
    practice_s: float = 60.0
    """Seconds of practice before each condition (0: none)."""
    episode_seconds: float = 20.0
    """Episode length in seconds (the paper: 20); times hz, the episode length in steps (pinned)."""
    arch: str = "full"
    """The network every session uses (pinned)."""
    hz: float = 20.0
    """The control rate every session runs at (pinned)."""
    seed: int = 0
    """Seed of the network and the episodes (pinned per participant)."""
    credit_steps: int = 1
    """D-COACH / BD-COACH: a correction also labels the uncorrected steps before it, this many in all (pinned;
    1: the paper's pairing)."""
    reaction_steps: int = 0
    """D-COACH / BD-COACH: a scripted answer labels the step this many steps before it (pinned; 0: the
    step it arrives on, the paper's)."""
    press_reaction: float = ServeConfig.press_reaction
    """D-COACH / BD-COACH: a participant's key press or button judges the step this many seconds before
    the one it reaches, a person's reaction time (pinned; 0: the step it reaches, the paper's)."""
    seed_per_participant: bool = False
    """P01 gets --seed, P02 --seed + 1, ...; without it everyone gets the same seed, so the same network
    and episodes, and participants differ only in their teaching."""

    @property
    def methods(self) -> tuple[str, ...]:
        """The conditions as a tuple (blanks dropped)."""
        return tuple(c.strip() for c in self.conditions.split(",") if c.strip())


# the serve flag that sets each pinned value (seed and episode_steps come from the participant and
# episode_seconds * hz)
PINNED_FLAGS = {
    "arch": "--arch",
    "precision": "--precision",
    "hz": "--hz",
    "seed": "--seed",
    "episode_steps": "--episode-steps",
    "wm_updates_per_step": "--wm-updates-per-step",
    "feature_refresh": "--feature-refresh",
    "policy_share": "--policy-share",
    "wm_floor": "--wm-floor",
    "press_reaction": "--press-reaction",
    "rest_after": "--rest-after",
}
# settings added to version-2 files later: a file that lacks one runs with the behaviour from before it
LATER_SETTINGS = {"wm_floor": 0.0, "credit_steps": 1, "reaction_steps": 0, "press_reaction": 0.0, "rest_after": 0}


@dataclasses.dataclass(frozen=True)
class Study:
    name: str
    env: str
    conditions: tuple[str, ...]
    time_limit_s: float
    practice_s: float
    episode_seconds: float
    consent_version: str
    consent_text: str
    form: tuple[dict, ...]
    tlx: tuple[dict, ...]
    participants: dict[str, tuple[str, ...]]  # id -> order of conditions
    settings: StudySettings = StudySettings()
    seeds: dict[str, int] = dataclasses.field(default_factory=dict)  # id -> seed (missing: 0)
    version: int = STUDY_VERSION  # of the file it was loaded from

    def order(self, participant: str) -> tuple[str, ...]:
        check_participant_id(participant)
        if participant not in self.participants:
            raise StudioError(
                f"participant {participant!r} is not in study {self.name!r} "
                f"(it has {', '.join(self.participants)}); add them with `studio study init` or by editing the study file"
            )
        return self.participants[participant]

    def seed(self, participant: str) -> int:
        self.order(participant)
        return self.seeds.get(participant, 0)

    @property
    def episode_steps(self) -> int:
        return max(1, round(self.episode_seconds * self.settings.hz))

    def pinned(self, participant: str) -> dict:
        """What the study pins for this participant, by ServeConfig/CLI name (see PINNED_FLAGS)."""
        values = dataclasses.asdict(self.settings)
        return {**values, "seed": self.seed(participant), "episode_steps": self.episode_steps}

    def session_config(self, base, participant: str, method: str):
        """``base`` (a ServeConfig) with everything the study pins for this participant's ``method``."""
        s = self.settings
        return dataclasses.replace(
            base,
            env=self.env,
            method=method,
            participant=participant,
            seed=self.seed(participant),
            hz=s.hz,
            press_reaction=s.press_reaction,
            episode_steps=self.episode_steps,
            model=dataclasses.replace(base.model, arch=s.arch, precision=s.precision),
            world_model=dataclasses.replace(
                base.world_model,
                updates_per_step=s.wm_updates_per_step,
                feature_refresh=s.feature_refresh,
                policy_share=s.policy_share,
                wm_floor=s.wm_floor,
                rest_after=s.rest_after,
            ),
            dcoach=dataclasses.replace(base.dcoach, credit_steps=s.credit_steps, reaction_steps=s.reaction_steps),
        )

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "version": STUDY_VERSION,
            "env": self.env,
            "conditions": list(self.conditions),
            "time_limit_s": self.time_limit_s,
            "practice_s": self.practice_s,
            "episode_seconds": self.episode_seconds,
            "settings": dataclasses.asdict(self.settings),
            "consent": {"version": self.consent_version, "text": self.consent_text},
            "form": [dict(f) for f in self.form],
            "tlx": [dict(s) for s in self.tlx],
            "participants": [{"id": p, "order": list(order), "seed": self.seed(p)} for p, order in self.participants.items()],
        }


def check_participant_id(participant: str) -> str:
    if not isinstance(participant, str) or not PARTICIPANT_ID.match(participant):
        raise StudioError(f"bad participant id {participant!r}: a pseudonymous id like P01 (P and 2-3 digits)")
    return participant


def check_study_name(name: str) -> str:
    if not isinstance(name, str) or not STUDY_NAME.match(name):
        raise StudioError(f"bad study name {name!r}: 1-64 of A-Z a-z 0-9 _ - (starting with a letter or digit)")
    return name


def counterbalanced_orders(conditions: tuple[str, ...], participants: int) -> list[tuple[str, ...]]:
    """One order per participant: AB/BA alternating for two conditions, else the rows of a
    balanced Latin square in turn."""
    n = len(conditions)
    first, low, high = [0], 1, n - 1  # Williams: 0, 1, n-1, 2, n-2, ...
    while len(first) < n:
        first.append(low)
        low += 1
        if len(first) < n:
            first.append(high)
            high -= 1
    rows = [tuple(conditions[(x + r) % n] for x in first) for r in range(n)]
    if n % 2:  # odd: the mirrored rows too, so that each condition follows each other equally often
        rows += [tuple(reversed(row)) for row in rows]
    return [rows[i % len(rows)] for i in range(participants)]


def current_settings() -> StudySettings:
    """The settings a new study pins: serve's defaults today (``StudySettings()`` keeps version 1's)."""
    world_model = WorldModelConfig()
    return StudySettings(
        feature_refresh=world_model.feature_refresh,
        policy_share=world_model.policy_share,
        wm_floor=world_model.wm_floor,
        rest_after=world_model.rest_after,
    )


def new_study(name: str, plan: StudyPlan = StudyPlan(), *, settings: StudySettings | None = None) -> Study:
    """The study ``plan`` asks for: its participants all get ``plan.seed`` (the same network and
    episodes for everyone, so that they differ only in their teaching) or, with
    ``plan.seed_per_participant``, seed, seed+1, ... ``settings``: the other pinned settings
    (precision, world-model rate, feature refresh, policy share; default ``current_settings()``, serve's); its
    arch and hz are replaced by the plan's."""
    check_study_name(name)
    if not 1 <= plan.participants <= 999:
        raise StudioError(f"--participants must be in 1..999, got {plan.participants}")
    if plan.seed < 0:
        raise StudioError(f"--seed must be >= 0, got {plan.seed}")
    conditions = plan.methods
    if not conditions:
        raise StudioError(f"--conditions must name at least one method ({', '.join(PERSON_METHODS)}), got {plan.conditions!r}")
    settings = dataclasses.replace(
        settings or current_settings(),
        arch=plan.arch,
        hz=float(plan.hz),
        credit_steps=plan.credit_steps,
        reaction_steps=plan.reaction_steps,
        press_reaction=float(plan.press_reaction),
    )
    width = 2 if plan.participants < 100 else 3
    ids = [f"P{i:0{width}d}" for i in range(1, plan.participants + 1)]
    seeds = {pid: plan.seed + (i if plan.seed_per_participant else 0) for i, pid in enumerate(ids)}
    study = Study(
        name,
        plan.env,
        conditions,
        float(plan.time_limit_s),
        float(plan.practice_s),
        float(plan.episode_seconds),
        CONSENT_VERSION,
        CONSENT_TEXT,
        DEFAULT_FORM,
        TLX_SCALES,
        dict(zip(ids, counterbalanced_orders(conditions, plan.participants))),
        settings,
        seeds,
    )
    return validate(study.to_dict(), source="the new study")


def validate(data, *, source: str) -> Study:
    """A Study from a study file's JSON, or a StudioError naming the first problem."""

    def fail(message: str):
        raise StudioError(f"{source}: {message}")

    if not isinstance(data, dict):
        fail("the study file must hold a JSON object")
    version = data.get("version")
    if version not in VERSIONS or isinstance(version, bool):
        fail(f"version must be one of {VERSIONS} ({STUDY_VERSION} for new files), got {version!r}")
    known = {
        "name",
        "version",
        "env",
        "conditions",
        "time_limit_s",
        "practice_s",
        "episode_seconds",
        "consent",
        "form",
        "tlx",
        "participants",
    } | ({"settings"} if version >= 2 else set())
    unknown = sorted(set(data) - known)
    if unknown:
        hint = ' (a version-1 file has no settings: set "version": 2 and give each participant a "seed")' if "settings" in unknown else ""
        fail(f"unknown field(s) {unknown}; the fields are {sorted(known)}{hint}")
    missing = sorted(known - set(data))
    if missing:
        fail(f"missing field(s) {missing}")
    settings = _settings(data["settings"], fail) if version >= 2 else StudySettings()
    if not isinstance(data["name"], str) or not STUDY_NAME.match(data["name"]):
        fail(f"name {data['name']!r} must be 1-64 of A-Z a-z 0-9 _ -")
    from studio.envs import TASKS  # here, not at the top: the CLI's parser imports this module (StudyPlan), not the envs

    if data["env"] not in TASKS:
        fail(f"env must be one of {', '.join(TASKS)}, got {data['env']!r}")
    conditions = data["conditions"]
    if (
        not isinstance(conditions, list)
        or not conditions
        or any(c not in PERSON_METHODS for c in conditions)
        or len(set(conditions)) != len(conditions)
    ):
        fail(f"conditions must be distinct methods a person can teach with ({', '.join(PERSON_METHODS)}), got {conditions!r}")
    for key, low in (("time_limit_s", 1), ("practice_s", 0), ("episode_seconds", 1)):
        value = data[key]
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not low <= value <= 36_000:
            fail(f"{key} must be a number of seconds in [{low}, 36000], got {value!r}")
    consent = data["consent"]
    if (
        not isinstance(consent, dict)
        or not isinstance(consent.get("version"), str)
        or not consent["version"]
        or not isinstance(consent.get("text"), str)
        or len(consent["text"].strip()) < 20
    ):
        fail('consent must be {"version": "1.0", "text": "..."} with a non-empty version and a text of at least 20 characters')
    form = data["form"]
    if not isinstance(form, list):
        fail("form must be a list of fields")
    seen = set()
    for i, item in enumerate(form):
        if not isinstance(item, dict) or not FIELD_ID.match(str(item.get("id", ""))) or item["id"] in seen:
            fail(f"form[{i}] needs a unique id of lowercase letters, digits and _ (got {item!r:.80})")
        seen.add(item["id"])
        if not isinstance(item.get("label"), str) or not item["label"].strip():
            fail(f"form[{i}] ({item['id']}) needs a label")
        if item.get("type") not in FIELD_TYPES:
            fail(f"form[{i}] ({item['id']}): type must be one of {FIELD_TYPES}")
        if item["type"] == "choice":
            options = item.get("options")
            if not isinstance(options, list) or len(options) < 2 or not all(isinstance(o, str) and o for o in options):
                fail(f"form[{i}] ({item['id']}): a choice needs at least two non-empty options")
    tlx = data["tlx"]
    if not isinstance(tlx, list) or [s.get("id") for s in tlx if isinstance(s, dict)] != [s["id"] for s in TLX_SCALES]:
        fail(f"tlx must list the six NASA-TLX scales in order: {[s['id'] for s in TLX_SCALES]}")
    participants = data["participants"]
    if not isinstance(participants, list) or not participants:
        fail('participants must be a non-empty list of {"id": "P01", "order": [...]}')
    orders: dict[str, tuple[str, ...]] = {}
    seeds: dict[str, int] = {}
    for i, entry in enumerate(participants):
        pid = entry.get("id") if isinstance(entry, dict) else None
        if not isinstance(pid, str) or not PARTICIPANT_ID.match(pid):
            fail(f"participants[{i}]: id {pid!r} must be a pseudonymous id like P01")
        if pid in orders:
            fail(f"participants[{i}]: {pid} appears twice")
        order = entry.get("order")
        if not isinstance(order, list) or sorted(order) != sorted(conditions):
            fail(f"participants[{i}] ({pid}): order must be the conditions {conditions} in some order, got {order!r}")
        orders[pid] = tuple(order)
        extra = sorted(set(entry) - {"id", "order"} - ({"seed"} if version >= 2 else set()))
        if extra:
            fail(f"participants[{i}] ({pid}): unknown field(s) {extra}")
        if version >= 2:
            seed = entry.get("seed")
            if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**31:
                fail(f"participants[{i}] ({pid}): seed must be a whole number in [0, 2^31), got {seed!r}")
            seeds[pid] = seed
    return Study(
        data["name"],
        data["env"],
        tuple(conditions),
        float(data["time_limit_s"]),
        float(data["practice_s"]),
        float(data["episode_seconds"]),
        consent["version"],
        consent["text"],
        tuple(form),
        tuple(tlx),
        orders,
        settings,
        {pid: seeds.get(pid, 0) for pid in orders},
        version,
    )


def _settings(values, fail) -> StudySettings:
    names = [f.name for f in dataclasses.fields(StudySettings)]
    if isinstance(values, dict):
        values = {**LATER_SETTINGS, **values}
    if not isinstance(values, dict) or sorted(values) != sorted(names):
        fail(f"settings must be an object with exactly {names}, got {values!r:.120}")

    def number(key, low, high, *, whole=False, low_open=False):
        value = values[key]
        ok = (
            isinstance(value, (int, float))
            and not isinstance(value, bool)
            and math.isfinite(value)
            and (low < value if low_open else low <= value)
            and value <= high
            and (not whole or value == int(value))
        )
        if not ok:
            fail(
                f"settings.{key} must be {'a whole number' if whole else 'a number'} in "
                f"{'(' if low_open else '['}{low}, {high}], got {value!r}"
            )

    if values["arch"] not in ARCHS:
        fail(f"settings.arch must be one of {', '.join(ARCHS)}, got {values['arch']!r}")
    if values["precision"] not in PRECISIONS:
        fail(f"settings.precision must be one of {', '.join(PRECISIONS)}, got {values['precision']!r}")
    number("hz", 0, 100, low_open=True)
    if values["wm_updates_per_step"] is not None:
        number("wm_updates_per_step", 0, 1000)
    number("feature_refresh", 0, 10**9, whole=True)
    number("policy_share", 0, 1, low_open=True)
    number("wm_floor", 0, 1000)
    number("credit_steps", 1, 100, whole=True)
    number("reaction_steps", 0, 100, whole=True)
    number("press_reaction", 0, 1)
    number("rest_after", 0, 10**9, whole=True)
    return StudySettings(
        values["arch"],
        values["precision"],
        float(values["hz"]),
        None if values["wm_updates_per_step"] is None else float(values["wm_updates_per_step"]),
        int(values["feature_refresh"]),
        float(values["policy_share"]),
        float(values["wm_floor"]),
        int(values["credit_steps"]),
        int(values["reaction_steps"]),
        float(values["press_reaction"]),
        int(values["rest_after"]),
    )


def study_path(studies: Path, name: str) -> Path:
    return Path(studies) / check_study_name(name) / "study.json"


def data_folder(studies: Path, name: str, *, pilot: bool = False) -> Path:
    """Where a study's participants' progress lives (``participants/`` below it): the study's folder,
    or for pilot runs its ``pilot/`` folder, which also holds the pilot's sessions (``pilot/sessions``),
    so that a dry run never mixes with the participants and is removed with one folder."""
    folder = Path(studies) / check_study_name(name)
    return folder / "pilot" if pilot else folder


def pilot_sessions(studies: Path, name: str) -> Path:
    return data_folder(studies, name, pilot=True) / "sessions"


def load_study(studies: Path, name: str) -> Study:
    path = study_path(studies, name)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise StudioError(f"no study {name!r}: {path} is missing (create it with `studio study init {name}`)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StudioError(f"{path} cannot be read: {exc}") from None
    return validate(data, source=str(path))


def write_study(studies: Path, study: Study, *, overwrite: bool = False) -> Path:
    from studio.sessions.recorder import write_json_atomic

    path = study_path(studies, study.name)
    if path.exists() and not overwrite:
        raise StudioError(f"{path} exists already: edit it, or pick another name")
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, study.to_dict())
    return path
