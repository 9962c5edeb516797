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

It offers what the API reads of a real-time session (``view``, ``episodes``, ``running``,
``error``, ``learner.wm_iterations``), and ``evaluations`` besides.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from studio.config import ServeConfig
from studio.runtime.feedback import Feedback, FeedbackChannel
from studio.runtime.session import EpisodeSummary, View, _to_uint8, _versions, episode_row, step_message
from studio.runtime.teachers import TeacherHub
from studio.sessions import Recorder, new_session_id
from studio.simulate import QUALITY_FIELDS, SeedRun, normalize, reference_returns
from studio.teachers import Correction
from studio.teachers.mirror import teacher_context

WAIT_SLICE = 0.05  # seconds between checks for a stop or a teacher while waiting


class _LearnerView:
    """What the API reads of a real-time session's learner thread, for the run's learners."""

    def __init__(self, run: SeedRun) -> None:
        self._run = run
        self.error: str | None = None
        self.received: deque = deque(maxlen=100_000)  # (step, h, teacher action) of each step with feedback

    @property
    def wm_iterations(self) -> int:
        return self._run.world_model.trainer.iterations

    @property
    def loss_curve(self) -> list:
        return []


class LockstepSession:
    """A lockstep session from creation to ``close()`` (or to its ``steps``, when it closes itself).

    Args:
        config: a ServeConfig with clock "lockstep".
        channel: where the API puts the teachers' answers.
        world_model_init: a world model to start from, as ``SeedRun``'s (session.json names it).
    """

    def __init__(self, config: ServeConfig, channel: FeedbackChannel | None = None, *, start_running: bool = True,
                 metadata: dict | None = None, world_model_init=None) -> None:
        self.config = config
        self.channel = channel or FeedbackChannel()
        self.teachers = TeacherHub()
        simulate = config.simulate_config()
        self.references = reference_returns(simulate)  # the normalisation's 0 and 1, as simulate's
        self.run = SeedRun(simulate, config.seed, world_model_init)
        self.env = self.run.env
        self.action_dim = self.env.action_dim
        self.id = new_session_id(config.env, config.method)
        self.folder = Path(config.sessions_dir) / self.id
        self.recorder = Recorder(self.folder, {
            "id": self.id, "env": config.env, "method": config.method, "participant": config.participant,
            "clock": "lockstep", "config": config.to_dict(), "versions": _versions(),
            "world_model_init": world_model_init.record() if world_model_init is not None else None,
            **({"stages": [self._stage_record()]} if self.run.curriculum else {}), **(metadata or {}),
        })
        self.learner = _LearnerView(self.run)
        self.episodes: list[EpisodeSummary] = []
        self.evaluations: list[dict] = []
        self.periods: deque = deque(maxlen=100_000)
        self.applied: deque = deque(maxlen=100_000)
        self.timeouts = 0
        self.finished = threading.Event()
        self._finishing = threading.Lock()
        self._running = threading.Event()
        if start_running:
            self._running.set()
        self._stop = threading.Event()
        self._episode_started = time.time()
        self._announced_episode = 0
        self._evaluation(self.run.curve[0])
        self.view = self._view(None, None)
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
        last = None
        try:
            while not self._stop.is_set() and not self.run.done:
                if not self._running.is_set() or self.teachers.count() == 0:
                    last = None
                    self._stop.wait(WAIT_SLICE)
                    continue
                now = time.monotonic()
                if last is not None:
                    self.periods.append(now - last)
                last = now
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
        self.teachers.announce(step_message(step, run.episode, episode_step, agent_action, False, obs,
                                            state if self.config.allow_scripted_teacher else None, run.taught))
        feedback = self._wait_answer(step)
        t_take = time.time()
        correction = self._interpret(feedback)
        frames_before = self.env.last_frame
        outcome = run.finish_step(correction)
        gave = outcome["gave"]
        if feedback is not None and gave:
            self.applied.append((feedback.t_client, feedback.t_server, t_take, step))
            self.recorder.event({"type": "applied", "step": step, "source": feedback.source, "client": feedback.client,
                                 "control": feedback.control, "t_client": feedback.t_client, "t_server": feedback.t_server,
                                 "t_step": t_take, "used": gave})
        if gave:
            self.learner.received.append((step, correction.h.copy(), correction.action))
        self.recorder.step({
            "step": step, "episode": run.episode if outcome["episode_end"] is None else run.episode - 1,
            "t": episode_step, "wall": t_wall, "eval": False, "obs": _to_uint8(obs), "predicted": np.zeros((1, 1), np.uint8),
            "agent_action": agent_action, "executed_action": np.asarray(outcome["executed"], np.float32),
            "h": correction.h, "teacher_action": correction.action if correction.action is not None
            else np.full(self.action_dim, np.nan, np.float32),
            "source": feedback.source if feedback is not None and gave else "",
            "client": feedback.client if feedback is not None and gave else "",
            "teacher_erred": bool(gave and correction.erred),
            "reward": outcome["reward"], "state": state,
            **({"stage": run.curriculum.stages[stage].name} if run.curriculum else {}),
        })
        if run.stage != stage:  # the stage's last step: the next one has begun
            records = list(self.recorder.metadata.get("stages", [])) + [self._stage_record()]
            self.recorder.update_metadata({"stages": records})
            self.recorder.event({"type": "stage", "stage": run.stage_name, "index": run.stage, "step": step,
                                 "wall": time.time()})
        if outcome["episode_end"] is not None:
            terminal = outcome["terminal"]
            self.recorder.terminal(run.episode - 1, _to_uint8(terminal["obs"]), terminated=terminal["terminated"],
                                   truncated=terminal["truncated"])
            end = outcome["episode_end"]
            previous_end = self.episodes[-1].end_step if self.episodes else 0
            summary = EpisodeSummary(run.episode - 1, False, end["return"], step - previous_end, end["feedback_steps"], step)
            self.episodes.append(summary)
            self.recorder.episode(episode_row(summary, time.time() - self._episode_started))
            self._episode_started = time.time()
        if outcome["evaluated"] is not None:
            self._evaluation(outcome["evaluated"])
        self.view = self._view(frames_before, feedback if gave else None)

    @property
    def stage_info(self) -> dict | None:
        """The current stage, as a real-time session's ``stage_info``."""
        return None if self.run.curriculum is None else self.run.curriculum.info(self.run.stage)

    def next_stage(self) -> bool:  # a lockstep run moves on at its stages' steps
        self.recorder.event({"type": "ignored", "what": "next_stage", "wall": time.time(), "step": self.step})
        return False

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

    def _interpret(self, feedback: Feedback | None) -> Correction:
        """The API checked the answer; here it becomes the learning rule's Correction."""
        silent = Correction(np.zeros(self.action_dim, np.float32))
        if feedback is None:
            return silent
        if self.config.method == "dcoach":
            return silent if feedback.h is None else Correction(feedback.h.astype(np.float32), erred=feedback.erred)
        return silent if feedback.action is None else silent._replace(action=feedback.action.astype(np.float32),
                                                                      erred=feedback.erred)

    def _evaluation(self, point: dict) -> None:
        mean = float(np.mean(point["returns"]))
        record = {"step": point["step"], "returns": [float(r) for r in point["returns"]], "return_mean": mean,
                  "normalized": float(normalize(mean, self.references)),
                  "mistakes": int(point.get("mistakes", 0)),  # answers flagged erred since the last evaluation
                  **{name: point.get(name) for name in QUALITY_FIELDS}}
        self.evaluations.append(record)
        self.recorder.event({"type": "evaluation", "wall": time.time(), **record})
        self.teachers.announce({"type": "evaluation", **record})

    def _view(self, scene, feedback) -> View:
        zeros = np.zeros(self.action_dim, np.float32)
        agent = self.run.agent_action if self.run.agent_action is not None else zeros
        return View(self.run.step, self.run.episode, 0, False, self.running, scene if scene is not None else self.env.last_frame,
                    self.run.obs, None, agent, agent, feedback, self.run.step / self.config.hz)

    def _finish(self, status: str) -> None:
        with self._finishing:
            if self.finished.is_set():
                return
            self.finished.set()
            try:
                result = self.run.close()
                self.recorder.event({"type": "finished", "wall": time.time(), "step": self.step, "status": status,
                                     "feedback_steps": result["feedback_steps"], "mistakes": result["mistakes"],
                                     "wm_updates": result["wm_updates"],
                                     "policy_updates": result["policy_updates"], "timeouts": self.timeouts})
            finally:
                self.teachers.announce({"type": "end", "step": self.step, "status": status})
                self.recorder.close(status)
