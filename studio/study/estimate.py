"""How long one participant takes, for booking rooms and telling people what they sign up for.

The timed phases take what the study file says (time taught: a pause stops the countdown, so
pauses come on top); everything the participant reads or answers gets a stated allowance, the
figure to change if a pilot run shows otherwise. `studio study show` prints the breakdown.
"""

from __future__ import annotations

import dataclasses

from studio.study.config import Study

# seconds allowed for what is not timed (a first-time participant reading at an ordinary pace)
ALLOWANCE_S = {
    "consent": 120,  # read the consent text, ask a question
    "form": 90,  # five multiple-choice questions
    "instructions": 60,  # per condition: read the instructions
    "tlx": 120,  # per condition: six NASA-TLX sliders
    "preference": 90,  # the forced choice and a sentence of reason
    "session_start": 15,  # per practice or teaching session: building the network, the first frame
}


@dataclasses.dataclass(frozen=True)
class Part:
    what: str
    seconds: float
    detail: str
    times: int = 1  # how often it happens (per condition: the number of conditions)

    @property
    def total_s(self) -> float:
        return self.seconds * self.times


def estimate(study: Study) -> list[Part]:
    """The parts of one participant's visit, in order; sum their ``total_s`` for the whole."""
    n = len(study.conditions)
    hz = study.settings.hz
    sessions = n * (2 if study.practice_s > 0 else 1)
    parts = [
        Part("consent", ALLOWANCE_S["consent"], "allowance"),
        Part("form", ALLOWANCE_S["form"], "allowance"),
        Part("instructions", ALLOWANCE_S["instructions"], "allowance, per condition", n),
    ]
    if study.practice_s > 0:
        parts.append(Part("practice", study.practice_s, f"{round(study.practice_s * hz)} steps at {hz:g} Hz, per condition", n))
    parts += [
        Part(
            "teaching",
            study.time_limit_s,
            f"{round(study.time_limit_s * hz)} steps at {hz:g} Hz ({study.time_limit_s / study.episode_seconds:.0f} "
            f"episodes of {study.episode_steps} steps), per condition",
            n,
        ),
        Part("NASA-TLX", ALLOWANCE_S["tlx"], "allowance, per condition", n),
    ]
    if n > 1:
        parts.append(Part("preference", ALLOWANCE_S["preference"], "allowance"))
    parts.append(Part("session starts", ALLOWANCE_S["session_start"], "allowance, per session", sessions))
    return parts


def _clock(seconds: float) -> str:
    seconds = round(seconds)
    return f"{seconds // 60}:{seconds % 60:02d}"


def format_estimate(study: Study) -> str:
    parts = estimate(study)
    total = sum(p.total_s for p in parts)
    timed = sum(p.total_s for p in parts if p.what in ("practice", "teaching"))
    lines = [f"time per participant: about {total / 60:.0f} min ({timed / 60:.0f} min of it timed teaching; pauses come on top)"]
    for part in parts:
        times = f" x{part.times}" if part.times > 1 else ""
        lines.append(f"  {part.what:<15} {_clock(part.seconds):>6}{times:<4} = {_clock(part.total_s):>6}  {part.detail}")
    return "\n".join(lines)
