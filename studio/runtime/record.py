"""What a session writes to its folder, the same for both clocks: one step pipeline's recording end.

Both sessions (``TeachingSession``, real time; ``LockstepSession``) build their session.json
with ``session_metadata`` and write through a ``SessionLog``, so a real-time session and a
lockstep session record the same step columns (``StepRecord``), the same ``applied`` event and the
same episode rows. Its place in the two data flows:

    key press -> learner update   the loop took the feedback (``FeedbackChannel.take``) and applied
                                  it -> SessionLog.step: an ``applied`` event (the press's client
                                  time, the server's, the step's, the frame's) and the step record
    env step -> browser frame     beside the View the loop publishes, the step's record -> the
                                  Recorder (one-second chunks, off the loop's thread)
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
import torch

from studio.core.config import ServeConfig
from studio.envs import to_uint8
from studio.learners.base import Correction
from studio.runtime.feedback import Feedback
from studio.runtime.protocol import EpisodeSummary
from studio.sessions import Recorder

NOT_RECORDED = np.zeros((1, 1), np.uint8)  # the predicted column of a step whose prediction is not kept


class StepRecord(NamedTuple):
    """One step of steps/NNNNNN.npz (A: action dimensions)."""

    step: int  # total steps, from 1
    episode: int
    t: int  # the step within its episode, from 0
    wall: float  # time.time() when the step began
    eval: bool  # an evaluation episode's (the policy alone)
    obs: np.ndarray  # (64, 64) uint8: the network's input
    predicted: np.ndarray  # (64, 64) uint8, the world model's next frame, or (1, 1) zeros: not recorded
    agent_action: np.ndarray  # (A,) the policy's
    executed_action: np.ndarray  # (A,) float32, what the env got
    h: np.ndarray  # (A,) D-COACH's h in {-1, 0, 1} (zeros: none)
    teacher_action: np.ndarray  # (A,) float32, NaN where the teacher gave none
    source: str  # keyboard, button or scripted where feedback was used, else ""
    client: str  # who gave it, else ""
    teacher_erred: bool  # the teacher said the feedback used was one of its deliberate mistakes
    reward: float
    state: np.ndarray  # the env's true state before the step
    stage: str | None  # with stages: the stage's name (the column exists only then)

    def columns(self) -> dict:
        """The Recorder's columns (``stage`` only with stages)."""
        record = self._asdict()
        if record["stage"] is None:
            del record["stage"]
        return record


def session_metadata(
    config: ServeConfig, session_id: str, *, world_model_init=None, stages: list | None = None, extra: dict | None = None
) -> dict:
    """session.json's first contents: the config, the software versions, the world model the session
    starts from (null: a cold start), with stages the first one's record, and ``extra`` (a study's)."""
    return {
        "id": session_id,
        "env": config.env,
        "method": config.method,
        "participant": config.participant,
        "clock": config.clock,
        "config": config.to_dict(),
        "versions": versions(),
        "world_model_init": world_model_init.record() if world_model_init is not None else None,
        **({"stages": stages} if stages else {}),
        **(extra or {}),
    }


def versions() -> dict:
    """The versions of the software a session ran with."""
    import gymnasium
    import viser

    import studio

    return {
        "studio": getattr(studio, "__version__", "0"),
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "viser": viser.__version__,
        "numpy": np.__version__,
    }


def episode_row(summary: EpisodeSummary, duration: float) -> dict:
    """A row of episodes.csv."""
    return {
        "episode": summary.episode,
        "eval": int(summary.evaluation),
        "return": round(summary.ret, 4),
        "length": summary.length,
        "feedback_steps": summary.feedback_steps,
        "first_step": summary.end_step - summary.length + 1,
        "duration_s": round(duration, 3),
        "wall_end": round(time.time(), 3),
    }


class SessionLog:
    """Writes a session's steps, applied feedback, episode ends and stages through its Recorder.

    Args:
        recorder: the session folder's recorder.
        action_dim: action dimensions.
        record_predictions: keep each step's predicted frame (``ServeConfig.record_predictions``).
    """

    def __init__(self, recorder: Recorder, *, action_dim: int, record_predictions: bool) -> None:
        self.recorder = recorder
        self.action_dim = action_dim
        self.record_predictions = record_predictions

    def step(
        self,
        *,
        step: int,
        episode: int,
        t: int,
        wall: float,
        evaluating: bool,
        obs: np.ndarray,
        predicted: np.ndarray | None,
        agent_action: np.ndarray,
        executed: np.ndarray,
        correction: Correction,
        feedback: Feedback | None,
        gave: bool,
        reward: float,
        state: np.ndarray,
        stage: str | None,
        t_take: float,
        t_frame: float,
    ) -> StepRecord:
        """Record one step: the ``applied`` event of its feedback, then its StepRecord.

        Every press or answer the loop took, on either clock, is an ``applied`` event, its ``used``
        saying whether it corrected (a stage may ignore a key); a lockstep teacher's silence is none.
        ``correction``: what the learning rule got (``keys.interpret``), ``gave``: whether it
        corrected; ``t_take``: when the step's feedback was decided, ``t_frame``: when the env had
        stepped (both time.time())."""
        if feedback is not None and not feedback.silent:
            self.recorder.event(
                {
                    "type": "applied",
                    "step": step,
                    "source": feedback.source,
                    "client": feedback.client,
                    "control": feedback.control,
                    "t_client": feedback.t_client,
                    "t_server": feedback.t_server,
                    "t_step": t_take,
                    "t_frame": t_frame,
                    "used": gave,
                }
            )
        used = feedback is not None and gave
        record = StepRecord(
            step=step,
            episode=episode,
            t=t,
            wall=wall,
            eval=evaluating,
            obs=to_uint8(obs),
            predicted=to_uint8(predicted) if self.record_predictions and predicted is not None else NOT_RECORDED,
            agent_action=agent_action,
            executed_action=np.asarray(executed, np.float32),
            h=correction.h,
            teacher_action=correction.action if correction.action is not None else np.full(self.action_dim, np.nan, np.float32),
            source=feedback.source if used else "",
            client=feedback.client if used else "",
            teacher_erred=bool(gave and correction.erred),
            reward=reward,
            state=state,
            stage=stage,
        )
        self.recorder.step(record.columns())
        return record

    def episode_end(self, summary: EpisodeSummary, duration: float) -> None:
        """A row of episodes.csv."""
        self.recorder.episode(episode_row(summary, duration))

    def terminal(self, episode: int, obs: np.ndarray, *, terminated: bool, truncated: bool) -> None:
        """An episode's last observation (terminal/)."""
        self.recorder.terminal(episode, to_uint8(obs), terminated=terminated, truncated=truncated)

    def stage_begun(self, record: dict, *, index: int, step: int) -> None:
        """A stage began after ``step``: its record joins session.json's ``stages``, and an event."""
        self.recorder.update_metadata({"stages": list(self.recorder.metadata.get("stages", [])) + [record]})
        self.recorder.event({"type": "stage", "stage": record["name"], "index": index, "step": step, "wall": time.time()})
