"""The study file: what a user study is, written by `studio study init`, editable by hand, and
checked on every load with messages that say which field is wrong and how to fix it.

    studies/NAME/study.json
      name, version, env, conditions (methods), time_limit_s, practice_s, episode_seconds,
      consent {version, text}, form [{id, label, type: choice|text, options}],
      tlx [the six NASA-TLX scales], participants [{id: P01, order: [condition, ...]}]

Participants are pseudonymous: an id P01..PNN is their only key; the file holds no personal data
and can be shared. Orders are counterbalanced: with two conditions AB and BA alternate (evenly
for an even count); with more, rows of a balanced Latin square (Williams design; each condition
in each position equally often and, for an even number of conditions, each one following each
other once).
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

from studio.config import METHODS
from studio.envs import TASKS
from studio.errors import StudioError

STUDY_VERSION = 1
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
    {"id": "age_range", "label": "Age range", "type": "choice", "options": ["18-24", "25-34", "35-44", "45-54", "55-64", "65+", "prefer not to say"]},
    {"id": "handedness", "label": "Handedness", "type": "choice", "options": ["right", "left", "both", "prefer not to say"]},
    {"id": "video_games", "label": "Experience with video games", "type": "choice", "options": ["none", "a little", "some", "a lot"]},
    {"id": "robots", "label": "Experience with robots", "type": "choice", "options": ["none", "a little", "some", "a lot"]},
    {"id": "machine_learning", "label": "Experience with machine learning", "type": "choice", "options": ["none", "a little", "some", "a lot"]},
)
# NASA-TLX: six scales, 0-100 in steps of 5 (Hart & Staveland 1988), low and high anchors
TLX_SCALES = (
    {"id": "mental", "label": "Mental demand: how mentally demanding was the task?", "low": "very low", "high": "very high"},
    {"id": "physical", "label": "Physical demand: how physically demanding was the task?", "low": "very low", "high": "very high"},
    {"id": "temporal", "label": "Temporal demand: how hurried or rushed was the pace of the task?", "low": "very low", "high": "very high"},
    {"id": "performance", "label": "Performance: how successful were you in accomplishing what you were asked to do?", "low": "perfect", "high": "failure"},
    {"id": "effort", "label": "Effort: how hard did you have to work to accomplish your level of performance?", "low": "very low", "high": "very high"},
    {"id": "frustration", "label": "Frustration: how insecure, discouraged, irritated, stressed and annoyed were you?", "low": "very low", "high": "very high"},
)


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

    def order(self, participant: str) -> tuple[str, ...]:
        check_participant_id(participant)
        if participant not in self.participants:
            raise StudioError(f"participant {participant!r} is not in study {self.name!r} "
                              f"(it has {', '.join(self.participants)}); add them with `studio study init` or by editing the study file")
        return self.participants[participant]

    def to_dict(self) -> dict:
        return {
            "name": self.name, "version": STUDY_VERSION, "env": self.env, "conditions": list(self.conditions),
            "time_limit_s": self.time_limit_s, "practice_s": self.practice_s, "episode_seconds": self.episode_seconds,
            "consent": {"version": self.consent_version, "text": self.consent_text},
            "form": [dict(f) for f in self.form], "tlx": [dict(s) for s in self.tlx],
            "participants": [{"id": p, "order": list(order)} for p, order in self.participants.items()],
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


def new_study(name: str, *, participants: int, conditions: tuple[str, ...], env: str, time_limit_s: float,
              practice_s: float, episode_seconds: float) -> Study:
    check_study_name(name)
    if not 1 <= participants <= 999:
        raise StudioError(f"--participants must be in 1..999, got {participants}")
    width = 2 if participants < 100 else 3
    ids = [f"P{i:0{width}d}" for i in range(1, participants + 1)]
    study = Study(name, env, tuple(conditions), float(time_limit_s), float(practice_s), float(episode_seconds),
                  CONSENT_VERSION, CONSENT_TEXT, DEFAULT_FORM, TLX_SCALES,
                  dict(zip(ids, counterbalanced_orders(tuple(conditions), participants))))
    return validate(study.to_dict(), source="the new study")


def validate(data, *, source: str) -> Study:
    """A Study from a study file's JSON, or a StudioError naming the first problem."""
    def fail(message: str):
        raise StudioError(f"{source}: {message}")

    if not isinstance(data, dict):
        fail("the study file must hold a JSON object")
    known = {"name", "version", "env", "conditions", "time_limit_s", "practice_s", "episode_seconds", "consent", "form",
             "tlx", "participants"}
    unknown = sorted(set(data) - known)
    if unknown:
        fail(f"unknown field(s) {unknown}; the fields are {sorted(known)}")
    missing = sorted(known - set(data))
    if missing:
        fail(f"missing field(s) {missing}")
    if data["version"] != STUDY_VERSION:
        fail(f"version must be {STUDY_VERSION}, got {data['version']!r}")
    if not isinstance(data["name"], str) or not STUDY_NAME.match(data["name"]):
        fail(f"name {data['name']!r} must be 1-64 of A-Z a-z 0-9 _ -")
    if data["env"] not in TASKS:
        fail(f"env must be one of {', '.join(TASKS)}, got {data['env']!r}")
    conditions = data["conditions"]
    if not isinstance(conditions, list) or not conditions or any(c not in METHODS[:2] for c in conditions) \
            or len(set(conditions)) != len(conditions):
        fail(f"conditions must be distinct methods a person can teach with ({', '.join(METHODS[:2])}), got {conditions!r}")
    for key, low in (("time_limit_s", 1), ("practice_s", 0), ("episode_seconds", 1)):
        value = data[key]
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not low <= value <= 36_000:
            fail(f"{key} must be a number of seconds in [{low}, 36000], got {value!r}")
    consent = data["consent"]
    if not isinstance(consent, dict) or not isinstance(consent.get("version"), str) or not consent["version"] \
            or not isinstance(consent.get("text"), str) or len(consent["text"].strip()) < 20:
        fail("consent must be {\"version\": \"1.0\", \"text\": \"...\"} with a non-empty version and a text of at least 20 characters")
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
        fail("participants must be a non-empty list of {\"id\": \"P01\", \"order\": [...]}")
    orders: dict[str, tuple[str, ...]] = {}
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
    return Study(data["name"], data["env"], tuple(conditions), float(data["time_limit_s"]), float(data["practice_s"]),
                 float(data["episode_seconds"]), consent["version"], consent["text"], tuple(form), tuple(tlx), orders)


def study_path(studies: Path, name: str) -> Path:
    return Path(studies) / check_study_name(name) / "study.json"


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
