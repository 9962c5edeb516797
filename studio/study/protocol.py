"""One participant's way through a study, step by step, kept on disk so that a crash or a reload
resumes at the right step.

    consent -> form -> for each condition in the participant's order:
        instructions:i -> practice:i (if the study has practice) -> teach:i -> tlx:i
    -> preference -> done

``studies/NAME/participants/P03.json`` holds the phase, the answers (consent version and time,
form, NASA-TLX per condition with the scales the participant moved, preference and reason) and
the ids of the sessions recorded in each teaching phase; it is rewritten atomically after every
step. The participant's id is the only key: no answer ever becomes part of a file or folder name.
A pilot run (a dry run by the experimenter or a scripted teacher) keeps its progress in
``studies/NAME/pilot/participants/`` instead, where no report or status of the participants looks.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from studio.core.errors import StudioError
from studio.study.config import Study, check_participant_id, data_folder

MAX_TEXT = 1000
TLX_STEP = 5


def phases(study: Study, participant: str) -> list[str]:
    order = study.order(participant)
    steps = ["consent", "form"]
    for i in range(len(order)):
        steps += [f"instructions:{i}"] + ([f"practice:{i}"] if study.practice_s > 0 else []) + [f"teach:{i}", f"tlx:{i}"]
    return steps + (["preference"] if len(order) > 1 else []) + ["done"]


class Protocol:
    """The participant's progress; ``answer`` checks and records one step and moves on.

    Args:
        study: the loaded study.
        participant: a pseudonymous id of the study.
        studies: the folder that holds the studies.
        pilot: a pilot run, kept apart from the participants' progress.
    """

    def __init__(self, study: Study, participant: str, studies: Path, *, pilot: bool = False) -> None:
        self.study = study
        self.participant = check_participant_id(participant)
        self.order = study.order(participant)
        self.phases = phases(study, participant)
        self.pilot = pilot
        self.path = progress_path(studies, study, participant, pilot=pilot)
        self.state = self._load()

    def _load(self) -> dict:
        if not self.path.exists():
            return {
                "participant": self.participant,
                "study": self.study.name,
                "order": list(self.order),
                "phase": self.phases[0],
                "history": [],
                "consent": None,
                "form": None,
                "conditions": [{"method": m, "sessions": {}, "tlx": None, "tlx_moved": None} for m in self.order],
                "preference": None,
            }
        try:
            state = json.loads(self.path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise StudioError(
                f"{self.path} cannot be read ({exc}); the participant's answers are in it: repair it or "
                "move it aside to start this participant again"
            ) from None
        if not isinstance(state, dict) or state.get("phase") not in self.phases or state.get("order") != list(self.order):
            raise StudioError(
                f"{self.path} does not match study {self.study.name!r} for {self.participant} "
                f"(its phase or order differs); move it aside to start this participant again"
            )
        return state

    def _save(self) -> None:
        from studio.sessions.recorder import write_json_atomic

        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(self.path, self.state)

    # -- where the participant is --------------------------------------------------------------
    @property
    def phase(self) -> str:
        return self.state["phase"]

    @property
    def kind(self) -> str:
        """consent, form, instructions, practice, teach, tlx, preference or done."""
        return self.phase.split(":")[0]

    @property
    def condition_index(self) -> int | None:
        return int(self.phase.split(":")[1]) if ":" in self.phase else None

    @property
    def method(self) -> str | None:
        index = self.condition_index
        return None if index is None else self.order[index]

    @property
    def done(self) -> bool:
        return self.phase == "done"

    def _advance(self) -> None:
        following = self.phases[self.phases.index(self.phase) + 1]
        self.state["history"].append({"phase": self.phase, "ended": time.time()})
        self.state["phase"] = following
        self._save()

    # -- steps -----------------------------------------------------------------------------
    def answer(self, phase: str, payload: dict | None = None) -> None:
        """Record the answer to ``phase`` (it must be the current one) and go to the next phase.

        consent: {"agree": true}; form: {field id: value}; instructions: {}; tlx: {scale id: 0..100
        in steps of 5, optionally "moved": [the scales the participant moved], which must then be all
        of them; the page sends it, an answer over the API without it records moved as null};
        preference: {"choice": a condition, "reason": text}. Teaching phases end with ``finish_session``.
        """
        if phase != self.phase:
            raise StudioError(f"{self.participant} is at {self.phase!r}, not {phase!r}")
        payload = payload if isinstance(payload, dict) else {}
        kind = self.kind
        if kind == "consent":
            if payload.get("agree") is not True:
                raise StudioError('consent: the participant must agree ("agree": true) to go on')
            self.state["consent"] = {"version": self.study.consent_version, "agreed_at": time.time()}
        elif kind == "form":
            self.state["form"] = self._form(payload)
        elif kind == "tlx":
            condition = self.state["conditions"][self.condition_index]
            condition["tlx"], condition["tlx_moved"] = self._tlx(payload), self._moved(payload)
        elif kind == "preference":
            choice, reason = payload.get("choice"), payload.get("reason", "")
            if choice not in self.order:
                raise StudioError(f"preference: choose one of {', '.join(self.order)}")
            if not isinstance(reason, str) or len(reason) > MAX_TEXT:
                raise StudioError(f"preference: the reason must be a text of at most {MAX_TEXT} characters")
            self.state["preference"] = {"choice": choice, "reason": reason.strip()}
        elif kind in ("practice", "teach"):
            raise StudioError(f"{phase} ends when its session does (finish_session)")
        elif kind == "done":
            raise StudioError(f"{self.participant} has finished the study")
        self._advance()

    def start_session(self, session_id: str) -> None:
        """The session a practice or teaching phase records into (kept, so that a crash resumes it)."""
        if self.kind not in ("practice", "teach"):
            raise StudioError(f"{self.phase} records no session")
        self.state["conditions"][self.condition_index]["sessions"][self.kind] = session_id
        self._save()

    def session_id(self) -> str | None:
        if self.kind not in ("practice", "teach"):
            return None
        return self.state["conditions"][self.condition_index]["sessions"].get(self.kind)

    def finish_session(self) -> None:
        if self.kind not in ("practice", "teach"):
            raise StudioError(f"{self.phase} is not a teaching phase")
        self._advance()

    def _form(self, payload: dict) -> dict:
        answers = {}
        for field in self.study.form:
            value = payload.get(field["id"])
            if field["type"] == "choice":
                if value not in field["options"]:
                    raise StudioError(f"form: {field['label']}: choose one of {', '.join(field['options'])}")
            elif not isinstance(value, str) or len(value) > MAX_TEXT:
                raise StudioError(f"form: {field['label']}: a text of at most {MAX_TEXT} characters")
            answers[field["id"]] = value
        unknown = sorted(set(payload) - set(answers))
        if unknown:
            raise StudioError(f"form: unknown field(s) {unknown}")
        return answers

    def _tlx(self, payload: dict) -> dict:
        scores = {}
        for scale in self.study.tlx:
            value = payload.get(scale["id"])
            if (
                not isinstance(value, (int, float))
                or isinstance(value, bool)
                or not math.isfinite(value)
                or not 0 <= value <= 100
                or value % TLX_STEP
            ):
                raise StudioError(f"NASA-TLX: {scale['id']} must be 0-100 in steps of {TLX_STEP}, got {value!r}")
            scores[scale["id"]] = int(value)
        return scores

    def _moved(self, payload: dict) -> list[str] | None:
        """The scales the participant moved (every one: a slider left where it started is no answer)."""
        moved = payload.get("moved")
        if moved is None:
            return None
        scales = [scale["id"] for scale in self.study.tlx]
        if not isinstance(moved, list) or not all(isinstance(m, str) for m in moved) or set(moved) - set(scales):
            raise StudioError(f"NASA-TLX: moved must list scales of {scales}, got {moved!r:.120}")
        untouched = [s for s in scales if s not in moved]
        if untouched:
            raise StudioError(f"NASA-TLX: move every slider (not moved yet: {', '.join(untouched)})")
        return scales


def progress_path(studies: Path, study: Study, participant: str, *, pilot: bool = False) -> Path:
    return data_folder(studies, study.name, pilot=pilot) / "participants" / f"{check_participant_id(participant)}.json"


def participants_progress(studies: Path, study: Study, *, pilot: bool = False) -> list[Protocol]:
    """Every participant of the study who has started (or, with ``pilot``, every pilot run), in id order."""
    return [
        Protocol(study, pid, studies, pilot=pilot) for pid in study.participants if progress_path(studies, study, pid, pilot=pilot).exists()
    ]
