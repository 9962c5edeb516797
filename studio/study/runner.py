"""`studio serve --study NAME --participant P03`: leads one participant through the protocol.

The runner owns the participant's ``Protocol`` and the teaching session of the current phase.
Questionnaire phases wait for an answer (``answer``, from the page or ``POST /api/study/answer``);
a practice or teaching phase starts a session with the phase's method (env, episode length, rate,
network, seed and world-model settings from the study file, whatever the base config says; the
study, condition, phase and pilot flag recorded in session.json), counts down the time
taught (a paused session's clock stops), and at the limit closes the session and moves on. After a
crash the runner starts at the recorded phase; a teaching phase resumes its own session (its
learner checkpoint and the time already taught).

It stands beside the two data flows, not on them: it reads what any session offers
(``studio.runtime.protocol.Session``: ``view.taught_seconds``, ``running``, ``finished``) and hands
each new session to the UI, which the key presses and the frames then go through.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from pathlib import Path

from studio.core.config import ServeConfig
from studio.core.errors import StudioError
from studio.core.methods import method as method_of
from studio.study.config import Study
from studio.study.protocol import Protocol

WATCH_SECONDS = 0.1


class StudyRunner:
    """One participant's run of a study.

    Args:
        study: the loaded study.
        participant: the participant's pseudonymous id.
        studies: the folder of the studies (progress files).
        base: the serve config the sessions start from (sessions folder, clock, API settings); what
            the study pins replaces its own values.
        make_session: ``(config, resume=folder|None, metadata=dict) -> Session``.
        on_session: called with each new session (the UI switches to it).
        pilot: a pilot run: progress under studies/NAME/pilot (``base`` should record its sessions
            under studies/NAME/pilot/sessions), never among the participants.
    """

    def __init__(
        self,
        study: Study,
        participant: str,
        *,
        studies: Path,
        base: ServeConfig,
        make_session: Callable,
        on_session: Callable | None = None,
        pilot: bool = False,
    ) -> None:
        self.study = study
        self.pilot = pilot
        self.protocol = Protocol(study, participant, studies, pilot=pilot)
        self.base = base
        self._make_session = make_session
        self._on_session = on_session
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self.session = None
        self.error: str | None = None
        if self.protocol.kind in ("practice", "teach"):
            self._start_session()
        self._thread = threading.Thread(target=self._watch, name="study", daemon=True)
        self._thread.start()

    # -- what the page shows ----------------------------------------------------------------
    def limit(self) -> float | None:
        kind = self.protocol.kind
        return self.study.practice_s if kind == "practice" else self.study.time_limit_s if kind == "teach" else None

    def state(self) -> dict:
        """The current step of the protocol, with what the page needs to show it."""
        with self._lock:
            protocol, study = self.protocol, self.study
            state = {
                "study": study.name,
                "participant": protocol.participant,
                "pilot": self.pilot,
                "phase": protocol.phase,
                "kind": protocol.kind,
                "method": protocol.method,
                "order": list(protocol.order),
                "position": None if protocol.condition_index is None else protocol.condition_index + 1,
                "conditions": len(protocol.order),
                "error": self.error,
            }
            kind = protocol.kind
            if kind == "consent":
                state.update(text=study.consent_text, version=study.consent_version)
            elif kind == "form":
                state.update(fields=[dict(f) for f in study.form])
            elif kind == "instructions":
                state.update(text=method_of(protocol.method).instructions, practice_s=study.practice_s, time_limit_s=study.time_limit_s)
            elif kind in ("practice", "teach"):
                taught = self.session.view.taught_seconds if self.session is not None else 0.0
                state.update(
                    session=self.session.id if self.session is not None else None,
                    limit_s=self.limit(),
                    remaining_s=max(0.0, self.limit() - taught),
                    running=bool(self.session is not None and self.session.running),
                )
            elif kind == "tlx":
                state.update(scales=[dict(s) for s in study.tlx])
            elif kind == "preference":
                state.update(choices=list(protocol.order))
            return state

    # -- steps -----------------------------------------------------------------------------
    def answer(self, phase: str, payload: dict | None = None) -> dict:
        """Answer the current questionnaire phase (StudioError for a wrong phase or answer)."""
        with self._lock:
            tlx_of = self.protocol.condition_index if self.protocol.kind == "tlx" else None
            self.protocol.answer(phase, payload)
            if tlx_of is not None:
                self._write_questionnaire(tlx_of)
            if self.protocol.kind in ("practice", "teach"):
                self._start_session()
            return self.state()

    def _write_questionnaire(self, index: int) -> None:
        """The condition's NASA-TLX also goes into its teaching session's folder (questionnaire.json)."""
        from studio.sessions.recorder import write_json_atomic

        condition = self.protocol.state["conditions"][index]
        session_id = condition["sessions"].get("teach")
        folder = Path(self.base.sessions_dir) / session_id if session_id else None
        if folder is not None and folder.is_dir():
            write_json_atomic(
                folder / "questionnaire.json",
                {
                    "study": self.study.name,
                    "participant": self.protocol.participant,
                    "condition": condition["method"],
                    "tlx": condition["tlx"],
                    "tlx_moved": condition.get("tlx_moved"),
                },
            )

    def pause(self, paused: bool) -> None:
        """The experimenter pauses (the countdown stops) or resumes the teaching session."""
        with self._lock:
            if self.session is None or self.protocol.kind not in ("practice", "teach"):
                raise StudioError(f"{self.protocol.phase}: nothing is running to pause")
            self.session.set_running(not paused)

    def _start_session(self) -> None:
        protocol = self.protocol
        existing = protocol.session_id()
        folder = Path(self.base.sessions_dir) / existing if existing else None
        config = self.study.session_config(self.base, protocol.participant, protocol.method)
        if config.clock == "lockstep":
            config = dataclasses.replace(config, steps=max(1, round(self.limit() * config.hz)))
            folder = None  # a lockstep run starts over (it reproduces a simulate run)
        resume = folder if folder is not None and (folder / "session.json").exists() else None
        metadata = {
            "study": self.study.name,
            "pilot": self.pilot,
            "condition": protocol.method,
            "phase": protocol.kind,
            "position": protocol.condition_index + 1,
            "form": protocol.state.get("form"),
            "consent_version": (protocol.state.get("consent") or {}).get("version"),
        }
        session = self._make_session(config, resume=resume, metadata=metadata)
        self.session = session  # the previous one was closed when its phase ended
        protocol.start_session(session.id)
        if self._on_session is not None:
            self._on_session(session)

    def _watch(self) -> None:
        while not self._stop.wait(WATCH_SECONDS):
            try:
                with self._lock:
                    session = self.session
                    if self.protocol.kind not in ("practice", "teach") or session is None:
                        continue
                    if session.view.taught_seconds >= self.limit() or session.finished.is_set():
                        session.close()
                        self.protocol.finish_session()
                        if self.protocol.kind in ("practice", "teach"):
                            self._start_session()
            except Exception as exc:  # shown on the page; the participant's progress is on disk
                self.error = f"{type(exc).__name__}: {exc}"
                time.sleep(1.0)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        with self._lock:
            if self.session is not None and self.protocol.kind in ("practice", "teach"):
                self.session.close("interrupted")
