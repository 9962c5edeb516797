"""Real session folders and participants' progress for the study tests, without running a learner."""

import itertools
import math

import numpy as np

from studio.sessions.recorder import Recorder
from studio.study.protocol import Protocol

FORM = {"age_range": "25-34", "handedness": "right", "video_games": "some", "robots": "none", "machine_learning": "a little"}
TLX = {"mental": 60, "physical": 10, "temporal": 45, "performance": 30, "effort": 55, "frustration": 20}
_NUMBERS = itertools.count()


def record_session(sessions, method, returns, *, participant="P01", study="pilot", succeed=(), steps=100, pilot=False, config=None):
    """A session folder written by the recorder: one ``steps``-step pendulum episode per return in
    ``returns``; the episodes numbered in ``succeed`` balanced (upright) throughout, the others hanging."""
    metadata = {
        "env": "pendulum",
        "method": method,
        "config": config or {"hz": 20.0},
        "study": study,
        "participant": participant,
        "pilot": pilot,
    }
    recorder = Recorder(sessions / f"20261213-{next(_NUMBERS):06d}-pendulum-{method}-{participant.lower()}", metadata)
    step = 0
    for episode, value in enumerate(returns, start=1):
        theta = 0.05 if episode in succeed else math.pi
        for t in range(steps):
            step += 1
            recorder.step(
                {
                    "step": step,
                    "episode": episode,
                    "t": t,
                    "eval": False,
                    "h": np.array([0.0]),
                    "state": np.array([theta, 0.0]),
                    "obs": np.zeros((64, 64), np.uint8),
                }
            )
        recorder.episode(
            {
                "episode": episode,
                "eval": 0,
                "return": float(value),
                "length": steps,
                "feedback_steps": 1,
                "first_step": step - steps + 1,
                "duration_s": steps / 20.0,
                "wall_end": 0.0,
            }
        )
    recorder.close()
    return recorder.folder.name


def take_part(
    study, studies, sessions, participant, *, until="done", tlx=None, returns=None, preference="dcoach", succeed=None, pilot=False
):
    """Lead ``participant`` through the protocol up to the phase ``until`` (not answered). ``tlx``,
    ``returns`` and ``succeed``: method -> NASA-TLX answer, the teaching session's returns, the
    succeeding episodes."""
    protocol = Protocol(study, participant, studies, pilot=pilot)
    steps = [("consent", lambda: protocol.answer("consent", {"agree": True})), ("form", lambda: protocol.answer("form", FORM))]
    for i, method in enumerate(protocol.order):
        steps.append((f"instructions:{i}", lambda i=i: protocol.answer(f"instructions:{i}")))
        for kind in (["practice"] if study.practice_s > 0 else []) + ["teach"]:

            def session(kind=kind, method=method):
                values = (returns or {}).get(method, [-300.0, -200.0]) if kind == "teach" else [-500.0]
                protocol.start_session(
                    record_session(
                        sessions,
                        method,
                        values,
                        participant=participant,
                        study=study.name,
                        succeed=(succeed or {}).get(method, ()) if kind == "teach" else (),
                        pilot=pilot,
                    )
                )
                protocol.finish_session()

            steps.append((f"{kind}:{i}", session))
        steps.append((f"tlx:{i}", lambda i=i, method=method: protocol.answer(f"tlx:{i}", (tlx or {}).get(method, TLX))))
    if len(protocol.order) > 1:
        steps.append(("preference", lambda: protocol.answer("preference", {"choice": preference, "reason": "it felt natural"})))
    for phase, do in steps:
        if phase == until:
            break
        do()
    return protocol
