"""What the UI, the API and the study runner read of a session, whichever clock it runs on.

``Session`` is the contract; ``TeachingSession`` (real time: the 20 Hz loop, the learner thread
beside it) and ``LockstepSession`` (every step waits for the scripted teacher; the learner inline,
as `studio simulate` runs it) both implement all of it, so nobody tells them apart by looking for
attributes. Its place in the two data flows:

    key press -> learner update   page or teacher --API--> session.controls (what the key means)
                                  -> session.channel (FeedbackChannel) -> the session's loop
                                  -> the learner; session.teachers announces each step to the teachers
    env step -> browser frame     the session's loop -> session.view (a View, replaced every step)
                                  + session.view_changed -> the UI publisher -> viser -> the page

``View`` and ``EpisodeSummary`` are what both sessions publish; ``LearnerView`` is what is read of
their learner.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import deque
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from studio.core.config import ServeConfig
from studio.runtime.feedback import Feedback, FeedbackChannel
from studio.runtime.keys import Controls
from studio.runtime.milestones import MilestoneTracker
from studio.runtime.teacher_hub import TeacherHub
from studio.sessions import Recorder


@dataclasses.dataclass(frozen=True)
class View:
    """What the UI shows, as of one step."""

    step: int
    episode: int
    episode_step: int
    evaluating: bool
    running: bool
    scene: np.ndarray  # the env's colour frame (H, W, 3) uint8
    obs: np.ndarray  # the network's input (64, 64) float in [0, 1]
    predicted: np.ndarray | None  # the world model's predicted next frame (64, 64)
    agent_action: np.ndarray
    executed_action: np.ndarray
    feedback: Feedback | None
    taught_seconds: float


@dataclasses.dataclass(frozen=True)
class EpisodeSummary:
    """A finished episode, as the return and feedback curves draw it (a row of episodes.csv)."""

    episode: int
    evaluation: bool
    ret: float
    length: int
    feedback_steps: int
    end_step: int


@runtime_checkable
class LearnerView(Protocol):
    """What is read of a session's learner (any thread)."""

    error: str | None  # learning stopped: why
    checkpoint_error: str | None  # the learner's state is not being saved: why
    received: deque  # (step, h, teacher action) of each step with feedback the learner got

    @property
    def wm_iterations(self) -> int: ...

    @property
    def policy_updates(self) -> int: ...

    @property
    def loss_curve(self) -> list[tuple[int, float]]:
        """(world-model iteration, mean loss) points."""
        ...

    def stats(self) -> dict | None:
        """Counters for /api/status and the benchmarks; None where the session keeps none beside
        its curve (lockstep: its run reports them when it finishes)."""
        ...


@runtime_checkable
class Session(Protocol):
    """A teaching session from its creation to ``close()``; every member may be read from any thread."""

    id: str
    folder: Path  # the session folder it records to
    config: ServeConfig
    action_dim: int
    controls: Controls  # its keys and buttons: what each one means under its method
    channel: FeedbackChannel  # where presses and teacher answers go
    teachers: TeacherHub  # the scripted teachers it announces its steps to
    recorder: Recorder
    learner: LearnerView
    view: View  # the latest step's; replaced, never mutated
    view_changed: threading.Event  # set at every new View (the UI clears it)
    episodes: list[EpisodeSummary]
    evaluations: list[dict]  # lockstep's scheduled evaluations (the fixed seeds); real time: none
    milestones: MilestoneTracker  # the page's "it has learned" sign
    finished: threading.Event  # set once it has run its course by itself (lockstep: its steps); real time: never
    resumed_from: int | None  # the step a resumed session went on after; None for a new one
    loop_priority: str  # the control loop's scheduling: "realtime" (SCHED_FIFO) or "normal"

    @property
    def step(self) -> int:
        """Steps taken so far."""
        ...

    @property
    def running(self) -> bool: ...

    @property
    def error(self) -> str | None:
        """Why learning or recording stopped, if it did."""
        ...

    @property
    def prediction_quality(self) -> dict | None:
        """The world model's next-frame error beside copying the frame (``PredictionQuality``)."""
        ...

    @property
    def stage_info(self) -> dict | None:
        """With stages: the current one's name, index, count, what it teaches, the next one's name."""
        ...

    @property
    def waiting_for_teacher(self) -> bool:
        """Nothing steps until a scripted teacher connects (lockstep); real time never waits."""
        ...

    def set_running(self, running: bool) -> None: ...

    def answer(
        self,
        step: int,
        latest: dict,
        *,
        client: str,
        source: str,
        h: np.ndarray | None,
        action: np.ndarray | None,
        t_client: float | None,
        erred: bool,
    ) -> None:
        """Take a scripted teacher's answer to ``step`` (``latest``: the newest step announced, never
        before ``step``; h and action both None: silence). AnswerRefused, with the reason, where the step may not be answered
        now: lockstep takes one answer for the step it waits on; real time one for any of the last
        ANSWER_WINDOW steps, applied to the next step it takes."""
        ...

    def course(self) -> dict | None:
        """For /api/status: the scheduled evaluations, done or waiting, and whether it has run its
        steps (lockstep); None where it has no course of its own (real time)."""
        ...

    def reset_episode(self) -> None: ...

    def evaluate(self) -> None:
        """The next episode is the policy alone (where the session takes requests for it)."""
        ...

    def next_stage(self) -> bool:
        """Move on to the next stage after this episode; False where it will not."""
        ...

    def undo(self, seconds: float = 3.0, *, client: str = "page") -> int | None:
        """Take back the corrections of the last ``seconds``: out of the learner, marked withdrawn in the
        record (nothing is deleted). The first step taken back, or None where the session has no undo."""
        ...

    def close(self, status: str = "complete") -> None: ...
