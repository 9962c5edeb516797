"""`studio study withdraw NAME P03`: a participant's data deleted on request, as the consent text
promises, with a record that the withdrawal happened.

Withdrawing removes the participant's progress file (consent, form, NASA-TLX, preference) and every
session recorded for them in this study: the ids in the progress file and any other session folder
whose session.json names this study and participant (a lockstep restart, or a crash between
starting a session and noting its id, can leave one that the progress file does not list). What
stays is ``studies/NAME/withdrawals.json``: the pseudonymous id and the time, no data, so that
`study status` and the report can say that someone withdrew, and `serve --study` does not record a
new person under the withdrawn id by mistake. Pilot runs are not participants: delete
``studies/NAME/pilot`` instead.

The steps are ordered so that an interrupted withdrawal can simply be run again: the sessions go
first, then the record is written, then the progress file (which lists the sessions) goes.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import shutil
import time
from pathlib import Path

from studio.core.errors import StudioError
from studio.sessions.catalog import SESSION_ID, check_session_id, effective_status, read_metadata
from studio.study.config import Study, data_folder
from studio.study.protocol import progress_path


@dataclasses.dataclass
class WithdrawalPlan:
    """What a withdrawal deletes (nothing is deleted until ``withdraw``)."""

    participant: str
    progress: Path | None  # the progress file, if there is one
    sessions: list[Path]  # session folders recorded for the participant in this study
    unreadable: list[Path]  # session folders whose session.json cannot be read (left alone: check them by hand)
    withdrawn_before: dict | None  # an earlier record of this participant's withdrawal

    @property
    def empty(self) -> bool:
        return self.progress is None and not self.sessions

    def describe(self) -> list[str]:
        lines = [f"  {self.progress} (the answers and the progress)"] if self.progress is not None else []
        return lines + [f"  {folder}/ (a recorded session)" for folder in self.sessions]


def withdrawals_path(studies: Path, study: Study) -> Path:
    return data_folder(studies, study.name) / "withdrawals.json"


def read_withdrawals(studies: Path, study: Study) -> dict[str, dict]:
    """participant id -> {"participant", "withdrawn_at" (epoch s), "withdrawn_at_utc"} of the study."""
    path = withdrawals_path(studies, study)
    if not path.exists():
        return {}
    try:
        records = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StudioError(f"{path} cannot be read ({exc}); it lists who withdrew: repair it") from None
    if not isinstance(records, list) or not all(isinstance(r, dict) and isinstance(r.get("participant"), str) for r in records):
        raise StudioError(f'{path} must be a list of {{"participant": ..., "withdrawn_at": ...}}')
    return {r["participant"]: r for r in records}


def plan_withdrawal(study: Study, studies: Path, sessions: Path, participant: str) -> WithdrawalPlan:
    """What withdrawing ``participant`` would delete; a StudioError for a bad or unknown id, or while one
    of their sessions is still running."""
    study.order(participant)  # a clear error for a malformed or unknown id, before any path is made from it
    progress = progress_path(studies, study, participant)
    listed = _listed_sessions(progress) if progress.exists() else set()
    folders, unreadable = [], []
    root = Path(sessions)
    candidates = sorted(p for p in root.iterdir() if p.is_dir() and SESSION_ID.match(p.name)) if root.is_dir() else []
    for folder in candidates:
        if not (folder / "session.json").exists():
            continue
        try:
            metadata = read_metadata(folder)
        except StudioError:
            if folder.name in listed:
                folders.append(folder)  # the progress file says it is theirs
            else:
                unreadable.append(folder)
            continue
        ours = metadata.get("study") == study.name and metadata.get("participant") == participant and not metadata.get("pilot")
        if folder.name in listed or ours:
            if effective_status(metadata) == "running":
                raise StudioError(f"{participant}'s session {folder.name} is still running: stop its server first, then withdraw")
            folders.append(folder)
    before = read_withdrawals(studies, study).get(participant)
    missing = sorted(listed - {folder.name for folder in folders})
    if missing and before is None:  # (after an interrupted withdrawal they are gone already)
        raise StudioError(
            f"{participant}'s progress file lists session(s) {', '.join(missing)} that are not in {root}: "
            "give the folder that holds them with --sessions (nothing was deleted)"
        )
    return WithdrawalPlan(participant, progress if progress.exists() else None, folders, unreadable, before)


def _listed_sessions(progress: Path) -> set[str]:
    """The session ids a progress file names (read leniently: a damaged file is deleted all the same)."""
    try:
        state = json.loads(progress.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return set()
    ids = set()
    for condition in state.get("conditions", []) if isinstance(state, dict) else []:
        for session_id in (condition.get("sessions") or {}).values() if isinstance(condition, dict) else []:
            try:
                ids.add(check_session_id(session_id))
            except StudioError:
                continue
    return ids


def withdraw(plan: WithdrawalPlan, study: Study, studies: Path, *, now: float | None = None) -> dict:
    """Delete what ``plan`` lists and keep (or keep the earlier) record; returns the record."""
    from studio.sessions.recorder import write_json_atomic

    for folder in plan.sessions:
        if folder.is_symlink():
            folder.unlink()
        elif folder.exists():
            shutil.rmtree(folder)
    record = plan.withdrawn_before
    if record is None:
        moment = time.time() if now is None else now
        record = {
            "participant": plan.participant,
            "withdrawn_at": moment,
            "withdrawn_at_utc": datetime.datetime.fromtimestamp(moment, datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        }
        records = list(read_withdrawals(studies, study).values()) + [record]
        path = withdrawals_path(studies, study)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, records)
    if plan.progress is not None:
        plan.progress.unlink(missing_ok=True)
    return record
