"""`studio serve --clock lockstep`: a session whose every step waits for the scripted teacher.

The session runs the very ``SeedRun`` of `studio simulate` (the same world-model chunks, the
same learning rule, the same evaluations on the same evaluation seeds); only the teacher's
answers come over ``/ws/teacher`` instead of from a local ``SimulatedTeacher``. So a lockstep
session with `studio teach` and a simulate run with the same seed and teacher settings give the
same curve, and automated runs go as fast as the CPU (not a 20 Hz clock) allows.

    loop:  no teacher connected -> wait (nothing steps)
           a = run.begin_step(); announce {"type": "step", ...}
           wait for the answer to this step (at most answer_timeout seconds, else none)
           run.finish_step(answer) -> record the step, episodes, evaluations

It implements ``studio.runtime.protocol.Session``, as the real-time session does, and records
through the same ``SessionLog``. In the key press -> learner update flow the "press" is the
teacher's answer to the step the loop waits on (``FeedbackChannel.answer``); the env step ->
browser frame flow ends at ``view`` (`studio serve` shows no browser UI for a lockstep session).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from studio.core.config import ServeConfig
from studio.results.curves import QUALITY_FIELDS, normalize
from studio.runtime.evaluation import reference_returns
from studio.runtime.feedback import AnswerRefused, Feedback, FeedbackChannel
from studio.runtime.keys import Controls, interpret
from studio.runtime.milestones import MilestoneTracker
from studio.runtime.protocol import EpisodeSummary, View
from studio.runtime.record import SessionLog, session_metadata
from studio.runtime.seed_run import SeedRun
from studio.runtime.teacher_hub import TeacherHub, step_message
from studio.runtime.world_model_io import WorldModelInit
from studio.sessions import Recorder, new_session_id
from studio.teachers.mirror import teacher_context

WAIT_SLICE = 0.05  # seconds between checks for a stop or a teacher while waiting


class _RunLearner:
    """The run's learners, read as a real-time session's learner thread is (a ``protocol.LearnerView``)."""

    def __init__(self, run: SeedRun) -> None:
        self._run = run
        self.error: str | None = None
        self.checkpoint_error: str | None = None  # a lockstep run writes no learner checkpoints
        self.received: deque = deque(maxlen=100_000)  # (step, h, teacher action) of each step with feedback

    @property
    def wm_iterations(self) -> int:
        return self._run.world_model.trainer.iterations

    @property
    def policy_updates(self) -> int:
        return self._run.learner.updates

    @property
    def loss_curve(self) -> list:
        return []

    def stats(self) -> None:  # the run's counters are in its "finished" event
        return None


class LockstepSession:
    """A lockstep session from creation to ``close()`` (or to its ``steps``, when it closes itself);
    a ``studio.runtime.protocol.Session``.

    Args:
        config: a ServeConfig with clock "lockstep".
        channel: where the API puts the teachers' answers.
        world_model_init: a world model to start from, as ``SeedRun``'s (session.json names it).
    """

    def __init__(
        self,
        config: ServeConfig,
        channel: FeedbackChannel | None = None,
        *,
        start_running: bool = True,
        metadata: dict | None = None,
        world_model_init: WorldModelInit | None = None,
    ) -> None:
        self.config = config
        self.channel = channel or FeedbackChannel()
        self.teachers = TeacherHub()
        simulate = config.simulate_config()
        self.references = reference_returns(simulate)  # the normalisation's 0 and 1, as simulate's
        self.run = SeedRun(simulate, config.seed, world_model_init)
        self.env = self.run.env
        self.action_dim = self.env.action_dim
        self.controls = Controls(config.env, config.method, self.action_dim)
        self.id = new_session_id(config.env, config.method)
        self.folder = Path(config.sessions_dir) / self.id
        self.recorder = Recorder(
            self.folder,
            session_metadata(
                config,
                self.id,
                world_model_init=world_model_init,
                stages=[self._stage_record()] if self.run.curriculum else None,
                extra=metadata,
            ),
        )
        # the teacher answers every step: its silences are no events, every other answer is (SessionLog.step)
        self.log = SessionLog(self.recorder, action_dim=self.action_dim, record_predictions=False)
        self.learner = _RunLearner(self.run)
        self.milestones = MilestoneTracker(config.env, config.hz)
        self.episodes: list[EpisodeSummary] = []
        self.undos: list[dict] = []  # never any: a lockstep run has no undo
        self.evaluations: list[dict] = []
        self.resumed_from: int | None = None  # a lockstep run always starts from its beginning
        self.timeouts = 0
        self.loop_priority = "normal"  # its loop waits on the teacher, not on a clock
        self.finished = threading.Event()
        self.view_changed = threading.Event()  # set at every new View
        self._finishing = threading.Lock()
        self._running = threading.Event()
        if start_running:
            self._running.set()
        self._stop = threading.Event()
        self._episode_started = time.time()
        self._announced_episode = 0
        self._evaluation(self.run.curve[0])
        self.view = self._view(None, None)
        self.view_changed.set()
        self._thread = threading.Thread(target=self._loop, name="lockstep-loop", daemon=True)
        self._thread.start()

    # -- what the API and the UI read --------------------------------------------------------
    @property
    def step(self) -> int:
        return self.run.step

    @property
    def running(self) -> bool:
        return self._running.is_set()

    @property
    def error(self) -> str | None:
        return self.learner.error or self.recorder.error

    @property
    def prediction_quality(self) -> dict | None:
        """The world model's next-frame error on the last evaluation's (held-out) frames, beside copying the frame."""
        point = self.run.curve[-1]
        return {name: point.get(name) for name in QUALITY_FIELDS} | {"step": point["step"], "evaluation": True}

    @property
    def waiting_for_teacher(self) -> bool:
        return self.teachers.count() == 0 and not self.finished.is_set()

    def set_running(self, running: bool) -> None:
        (self._running.set if running else self._running.clear)()
        self.recorder.event({"type": "run" if running else "pause", "wall": time.time(), "step": self.step})

    def answer(self, step: int, latest: dict, **given) -> None:
        """The one answer to the step the run waits on (``Session.answer``)."""
        if not self.channel.answer(step, **given):
            raise AnswerRefused(
                f"step {step} does not await an answer (the session waits on step {latest['step']}; each step takes one answer)"
            )

    def course(self) -> dict:
        return {
            "evaluations": self.evaluations,
            "finished": self.finished.is_set(),
            "waiting_for_teacher": self.waiting_for_teacher,
            "steps": self.config.steps,
        }

    def reset_episode(self) -> None:  # a lockstep run is the simulate run: its episodes end on their own
        self.recorder.event({"type": "ignored", "what": "reset_episode", "wall": time.time(), "step": self.step})

    def evaluate(self) -> None:  # it evaluates every eval_every steps
        self.recorder.event({"type": "ignored", "what": "evaluate", "wall": time.time(), "step": self.step})

    def close(self, status: str = "complete") -> None:
        self._stop.set()
        self._thread.join(timeout=60)
        self._finish(status)

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the session has run its ``steps`` (True) or ``timeout`` passes."""
        return self.finished.wait(timeout)

    # -- the loop --------------------------------------------------------------------------
    def _loop(self) -> None:
        try:
            while not self._stop.is_set() and not self.run.done:
                if not self._running.is_set() or self.teachers.count() == 0:
                    self._stop.wait(WAIT_SLICE)
                    continue
                self._tick()
        except Exception as exc:  # the env or the learner failed: stop stepping, keep what is recorded
            self.learner.error = f"lockstep loop stopped: {type(exc).__name__}: {exc}"
            self.recorder.event({"type": "error", "message": self.learner.error, "wall": time.time(), "step": self.step})
            return
        if self.run.done:
            self._finish("complete")

    def _tick(self) -> None:
        run = self.run
        if run.episode != self._announced_episode:
            self._announced_episode = run.episode
            context = teacher_context(self.env) if self.config.allow_scripted_teacher else None
            self.teachers.announce({"type": "episode", "episode": run.episode, "context": context})
        state, stage = run.state, run.stage
        agent_action = run.begin_step()
        step, obs = run.step, run.obs
        episode_step = step - (self.episodes[-1].end_step if self.episodes else 0) - 1
        t_wall = time.time()
        self.channel.expect(step)
        self.teachers.announce(
            step_message(
                step,
                run.episode,
                episode_step,
                agent_action,
                False,
                obs,
                state if self.config.allow_scripted_teacher else None,
                run.taught,
                run.stage_start,
            )
        )
        feedback = self._wait_answer(step)
        t_take = time.time()
        correction = interpret(feedback, method=self.config.method, action_dim=self.action_dim)
        frames_before = self.env.last_frame
        outcome = run.finish_step(correction)
        t_frame = time.time()
        correction, gave = outcome.correction, outcome.gave  # as the rule read it (masked to the stage's dims)
        if gave:
            self.learner.received.append((step, correction.h.copy(), correction.action))
        episode = run.episode if outcome.episode_end is None else run.episode - 1
        self.log.step(
            step=step,
            episode=episode,
            t=episode_step,
            wall=t_wall,
            evaluating=False,
            obs=obs,
            predicted=None,
            agent_action=agent_action,
            executed=outcome.executed,
            correction=correction,
            feedback=feedback,
            gave=gave,
            reward=outcome.reward,
            state=state,
            stage=run.curriculum.stages[stage].name if run.curriculum else None,
            t_take=t_take,
            t_frame=t_frame,
        )
        if outcome.episode_end is None:  # the page's sign reads the state after the step (an episode's
            self.milestones.step(run.state, gave, episode, step)  # last one: run.state is the next one's start)
        if run.stage != stage:  # the stage's last step: the next one has begun
            self.log.stage_begun(self._stage_record(), index=run.stage, step=step)
        if outcome.episode_end is not None:
            terminal = outcome.terminal
            self.log.terminal(run.episode - 1, terminal["obs"], terminated=terminal["terminated"], truncated=terminal["truncated"])
            end = outcome.episode_end
            previous_end = self.episodes[-1].end_step if self.episodes else 0
            summary = EpisodeSummary(run.episode - 1, False, end["return"], step - previous_end, end["feedback_steps"], step)
            self.episodes.append(summary)
            self.log.episode_end(summary, time.time() - self._episode_started)
            self._episode_started = time.time()
        if outcome.evaluated is not None:
            self._evaluation(outcome.evaluated)
        self.view = self._view(frames_before, feedback if gave else None)
        self.view_changed.set()

    @property
    def stage_info(self) -> dict | None:
        """The current stage, as a real-time session's ``stage_info``."""
        return None if self.run.curriculum is None else self.run.curriculum.info(self.run.stage)

    def next_stage(self) -> bool:  # a lockstep run moves on at its stages' steps
        self.recorder.event({"type": "ignored", "what": "next_stage", "wall": time.time(), "step": self.step})
        return False

    def undo(self, seconds: float = 3.0, *, client: str = "page") -> None:  # a lockstep run reproduces simulate's
        self.recorder.event({"type": "ignored", "what": "undo", "client": client, "wall": time.time(), "step": self.step})
        return None

    def _stage_record(self) -> dict:
        run = self.run
        return {**run.curriculum.stages[run.stage].record(), "start_step": run.step}

    def _wait_answer(self, step: int) -> Feedback | None:
        """The teachers' answer to ``step``; waits while none is connected, at most answer_timeout
        seconds of connected time in all."""
        waited = 0.0
        while not self._stop.is_set():
            if self.channel.wait_answer(step, WAIT_SLICE):
                return self.channel.take(step)
            if self.teachers.count() > 0:
                waited += WAIT_SLICE
                if waited >= self.config.answer_timeout:
                    late = self.channel.take(step)  # closes the step: no answer is accepted after this
                    if late is None:
                        self.timeouts += 1
                        self.recorder.event({"type": "timeout", "step": step, "wall": time.time()})
                    return late
        return self.channel.take(step)

    def _evaluation(self, point: dict) -> None:
        mean = float(np.mean(point["returns"]))
        record = {
            "step": point["step"],
            "returns": [float(r) for r in point["returns"]],
            "return_mean": mean,
            "normalized": float(normalize(mean, self.references)),
            "mistakes": int(point.get("mistakes", 0)),  # answers flagged erred since the last evaluation
            **{name: point.get(name) for name in QUALITY_FIELDS},
        }
        self.evaluations.append(record)
        self.recorder.event({"type": "evaluation", "wall": time.time(), **record})
        self.teachers.announce({"type": "evaluation", **record})

    def _view(self, scene, feedback) -> View:
        zeros = np.zeros(self.action_dim, np.float32)
        agent = self.run.agent_action if self.run.agent_action is not None else zeros
        return View(
            self.run.step,
            self.run.episode,
            0,
            False,
            self.running,
            scene if scene is not None else self.env.last_frame,
            self.run.obs,
            None,
            agent,
            agent,
            feedback,
            self.run.step / self.config.hz,
        )

    def _finish(self, status: str) -> None:
        with self._finishing:
            if self.finished.is_set():
                return
            self.finished.set()
            try:
                result = self.run.close()
                self.recorder.event(
                    {
                        "type": "finished",
                        "wall": time.time(),
                        "step": self.step,
                        "status": status,
                        "feedback_steps": result["feedback_steps"],
                        "mistakes": result["mistakes"],
                        "wm_updates": result["wm_updates"],
                        "policy_updates": result["policy_updates"],
                        "timeouts": self.timeouts,
                    }
                )
            finally:
                self.teachers.announce({"type": "end", "step": self.step, "status": status})
                self.recorder.close(status)
