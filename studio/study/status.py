"""`studio study status NAME`: where each participant stands, for the experimenter between sessions.

One row per participant of the study file: the phase they reached (or "not started", or
"withdrawn" with the date), the sessions recorded for them, the minutes taught in those sessions
(training steps on disk / the recorded rate: what the countdown counted, pauses excluded) and how
many of their answers are in (consent, form, NASA-TLX per condition, preference), naming the
missing ones. With ``pilot`` it shows the pilot runs instead (studies/NAME/pilot), which never
count among the participants. Reads only; a damaged file gives its row a problem, not a crash.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path

import numpy as np

from studio.core.errors import StudioError
from studio.sessions.catalog import read_metadata, session_folder
from studio.sessions.folder import read_columns
from studio.study.config import Study
from studio.study.protocol import Protocol, progress_path
from studio.study.withdraw import read_withdrawals


@dataclasses.dataclass
class ParticipantStatus:
    participant: str
    order: tuple[str, ...]
    phase: str  # a protocol phase, "not started", "withdrawn" or "unreadable"
    sessions: int = 0
    taught_s: float = 0.0
    answers: int = 0
    answers_due: int = 0
    missing: list[str] = dataclasses.field(default_factory=list)
    note: str = ""

    @property
    def finished(self) -> bool:
        return self.phase == "done"


def answers_due(protocol: Protocol) -> list[tuple[str, bool]]:
    """(answer, given) for each answer the participant's protocol asks for, in order."""
    state = protocol.state
    due = [("consent", state.get("consent") is not None), ("form", state.get("form") is not None)]
    due += [(f"tlx:{i}", condition.get("tlx") is not None) for i, condition in enumerate(state["conditions"])]
    if len(protocol.order) > 1:
        due.append(("preference", state.get("preference") is not None))
    return due


def taught_seconds(sessions: Path, session_id: str) -> float:
    """Training time on disk in one session: its non-evaluation steps at its recorded rate."""
    folder = session_folder(sessions, session_id)
    hz = float(read_metadata(folder).get("config", {}).get("hz", 20.0))
    evals = read_columns(folder, ("eval",))["eval"]
    return float(np.sum(~evals.astype(bool))) / hz


def participant_status(
    study: Study, studies: Path, sessions: Path, participant: str, *, withdrawn: dict | None = None, pilot: bool = False
) -> ParticipantStatus:
    order = study.order(participant)
    if withdrawn is not None and not pilot:
        return ParticipantStatus(participant, order, "withdrawn", note=f"withdrew {withdrawn.get('withdrawn_at_utc', '')}; data deleted")
    if not progress_path(studies, study, participant, pilot=pilot).exists():
        return ParticipantStatus(participant, order, "not started")
    try:
        protocol = Protocol(study, participant, studies, pilot=pilot)
    except StudioError as exc:
        return ParticipantStatus(participant, order, "unreadable", note=str(exc))
    row = ParticipantStatus(participant, order, protocol.phase)
    notes = []
    for condition in protocol.state["conditions"]:
        for session_id in condition.get("sessions", {}).values():
            try:
                row.taught_s += taught_seconds(sessions, session_id)
                row.sessions += 1
            except StudioError as exc:
                notes.append(str(exc))
    due = answers_due(protocol)
    row.answers, row.answers_due = sum(given for _, given in due), len(due)
    row.missing = [name for name, given in due if not given]
    row.note = "; ".join(notes)
    return row


def study_status(study: Study, studies: Path, sessions: Path, *, pilot: bool = False) -> list[ParticipantStatus]:
    withdrawals = read_withdrawals(studies, study)
    return [participant_status(study, studies, sessions, pid, withdrawn=withdrawals.get(pid), pilot=pilot) for pid in study.participants]


def format_status(study: Study, rows: list[ParticipantStatus], *, pilot: bool = False, pilot_runs: int = 0) -> str:
    """The readable table and a summary line (and the balance of the finished participants' orders)."""
    table = [("participant", "order", "phase", "sessions", "taught", "answers", "missing / note")]
    for row in rows:
        taught = f"{row.taught_s / 60:.1f} min" if row.sessions else "-"
        answers = f"{row.answers}/{row.answers_due}" if row.answers_due else "-"
        table.append(
            (
                row.participant,
                " -> ".join(row.order),
                row.phase,
                str(row.sessions) if row.sessions else "-",
                taught,
                answers,
                ", ".join(row.missing) + (f" ({row.note})" if row.note and row.missing else row.note),
            )
        )
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]) - 1)]
    lines = [f"study {study.name}" + (": PILOT runs (studies/NAME/pilot; not participants)" if pilot else "")]
    lines += ["  ".join(cell.ljust(width) for cell, width in zip(r, widths)) + "  " + r[-1] for r in table]
    counts = Counter(
        "finished" if r.finished else r.phase if r.phase in ("not started", "withdrawn", "unreadable") else "in progress" for r in rows
    )
    lines.append(
        ", ".join(f"{counts[k]} {k}" for k in ("finished", "in progress", "not started", "withdrawn", "unreadable") if counts[k])
        + f" (of {len(rows)})"
    )
    finished = Counter({" -> ".join(r.order): 0 for r in rows})
    finished.update(" -> ".join(r.order) for r in rows if r.finished)
    if sum(finished.values()) and len(set(finished.values())) > 1:
        lines.append(
            "orders of the finished participants are unbalanced: " + ", ".join(f"{order} {n}" for order, n in sorted(finished.items()))
        )
    if not pilot and pilot_runs:
        lines.append(f"pilot runs: {pilot_runs} in studies/{study.name}/pilot, not counted here (studio study status {study.name} --pilot)")
    return "\n".join(lines)
