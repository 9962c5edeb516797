"""The learning rules as the acting side sees them: one small description per method, the one place
that says what a teacher's answer is for it, who drives the env, and whether a person can teach it.

The keys (``studio.runtime.keys``), the API's checks (``studio.api.validation``), the simulated
teacher (``studio.teachers.simulated``), the configs and the page read these; how a rule learns
is its own business (``studio.learners``). A new rule is a learner module plus one entry here.
No torch here: `studio report` and the configs import it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class Method:
    """One learning rule, seen from the control loop.

    Args:
        name: its ``--method`` name.
        title: how people call it (the page, the reports).
        reads: what a teacher's answer is: "h" (a relative correction, a sign per action dimension)
            or "action" (the action the teacher wants, in [-1, 1]).
        drives: who the env obeys: "agent" (the teacher's answer only teaches), "teacher" (a
            given action is executed: HG-DAgger's take-over), "mixture" (DAgger: the teacher's action
            with probability beta(t), else the agent's).
        person: whether a person can teach it in the page (in real time, and as a study condition);
            DAgger wants an answer on every step, which only a script gives.
        help: what the keys do, for a newcomer (Markdown; ``{title}`` and ``{keys}`` are filled in).
        way: the way of teaching in a few words (the study's pages: "correcting", "taking over").
        guide: the first-time guide's line on what to press.
        instructions: the study's instructions before a session with it (Markdown).
    """

    name: str
    title: str
    reads: Literal["h", "action"]
    drives: Literal["agent", "teacher", "mixture"]
    person: bool
    help: str
    way: str
    guide: str
    instructions: str

    @property
    def reads_action(self) -> bool:
        return self.reads == "action"

    @property
    def answer(self) -> str:
        """The teacher message type that carries its answers on /ws/teacher."""
        return "action" if self.reads_action else "feedback"

    @property
    def label(self) -> str:
        """The way and the name, e.g. 'correcting (D-COACH)'."""
        return f"{self.way} ({self.title})"


_PUSH = (
    "**{title}: push the action this way.** While you hold a key (or a button), the agent's action "
    "is nudged in that direction on every step, and it learns from it at once. Keys: {keys}. "
    "Say *which way*, not how much; let go when it behaves."
)
_TAKE_OVER = (
    "**{title}: take over and drive.** While you hold a key (or a button), your command is "
    "executed instead of the agent's, and the agent learns to imitate it after each episode. Keys: {keys}. "
    "Let go to hand control back."
)

_PUSH_GUIDE = (
    "Hold an arrow key (or a button on the right) to push the agent's action that way; let go when it "
    "does the right thing. Say which way, not how much."
)
_TAKE_OVER_GUIDE = (
    "Hold an arrow key (or a button on the right) to take over and drive; let go to hand control back. "
    "The agent learns to imitate what you did."
)
_CORRECTING = (
    "You will teach the agent by **correcting** it. When it should push more one way, hold that arrow key "
    "(or the on-screen button) for as long as it should; let go when it does well. Say which way, not how much."
)
_TAKING_OVER = (
    "You will teach the agent by **taking over**. When it goes wrong, hold an arrow key: while you hold it, "
    "you drive (full push that way) and the agent learns from what you did. Let go to hand control back."
)

REGISTRY: dict[str, Method] = {
    m.name: m
    for m in (
        Method(
            "dcoach",
            "D-COACH",
            reads="h",
            drives="agent",
            person=True,
            help=_PUSH,
            way="correcting",
            guide=_PUSH_GUIDE,
            instructions=_CORRECTING,
        ),
        Method(
            "hg_dagger",
            "HG-DAgger",
            reads="action",
            drives="teacher",
            person=True,
            help=_TAKE_OVER,
            way="taking over",
            guide=_TAKE_OVER_GUIDE,
            instructions=_TAKING_OVER,
        ),
        Method(
            "dagger",
            "DAgger",
            reads="action",
            drives="mixture",
            person=False,
            help=_TAKE_OVER,
            way="taking over",
            guide=_TAKE_OVER_GUIDE,
            instructions=_TAKING_OVER,
        ),
        Method(
            "bdcoach",
            "BD-COACH",
            reads="h",
            drives="agent",
            person=True,
            help=_PUSH,
            way="correcting with a teacher model",
            guide=_PUSH_GUIDE,
            instructions=_CORRECTING,
        ),
    )
}

METHODS = tuple(REGISTRY)
PERSON_METHODS = tuple(name for name, m in REGISTRY.items() if m.person)


def method(name: str) -> Method:
    """The Method called ``name``; ValueError naming the choices for any other name."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}: choose one of {', '.join(METHODS)}") from None
