"""One real-time teaching session of `studio serve`: env, actor, control loop, learner thread and recorder.

    FeedbackChannel --take(step)--> control loop (fixed-rate clock; owns env + the actor's network)
        act -> keys.interpret (D-COACH h | HG-DAgger takeover) -> predicted frame -> env.step
        -> publish a View -> StepMessage to the learner thread, the step to the SessionLog
    learner thread -> weight snapshots -> loaded by the control loop between steps

The control loop never waits for learning. It implements ``studio.runtime.protocol.Session``, what
the UI, the API and the study runner read; ``View`` is the latest frames, counters and curves,
replaced (never mutated) every step. Both data flows (key press -> learner update, env step ->
browser frame) run through its control loop: docs/design.md draws them.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import torch

from studio.core.config import ServeConfig
from studio.core.threads import realtime_thread_priority
from studio.envs import make_env
from studio.envs.stages import Curriculum, curriculum_for, stage_heads
from studio.learners.base import Correction
from studio.learners.buffers import History
from studio.learners.world_model import PredictionQuality
from studio.model import Actor, Network
from studio.model import files as checkpoint
from studio.runtime.feedback import ANSWER_WINDOW, PRESS_SOURCES, AnswerRefused, Feedback, FeedbackChannel
from studio.runtime.keys import Controls, interpret
from studio.runtime.learner_thread import Checkpoint, EpisodeEnd, EpisodeStart, LearnerThread, StageSwitch, StepMessage, Withdraw
from studio.runtime.milestones import MilestoneTracker
from studio.runtime.protocol import EpisodeSummary, View
from studio.runtime.record import SessionLog, session_metadata
from studio.runtime.step import decide
from studio.runtime.teacher_hub import TeacherHub, step_message
from studio.runtime.world_model_io import WorldModelInit
from studio.sessions import Recorder, new_session_id
from studio.sessions.catalog import read_episode_rows, read_metadata
from studio.sessions.folder import read_columns
from studio.teachers.mirror import teacher_context

UNDO_SECONDS = 3.0  # what the page's undo takes back
MAX_UNDO_SECONDS = 10.0


class TeachingSession:
    """A real-time session from creation to ``close()`` (a ``studio.runtime.protocol.Session``).

    Args:
        config: env, method, seed, rate, model and learning configs.
        channel: where corrections come from (shared with the UI and the teacher API).
        metadata: more fields for session.json (a study's name, condition and phase).
        resume: an existing session folder to continue (``studio serve --resume``): its learner
            checkpoint (network, optimisers, buffers), step and episode counters and curves; new
            steps are appended to it.
        world_model_init: a world model to start from (``studio serve --world-model``, a new
            session only); session.json names it (``world_model_init``: null for a cold start).
    """

    def __init__(
        self,
        config: ServeConfig,
        channel: FeedbackChannel | None = None,
        *,
        start_running: bool = True,
        resume: Path | None = None,
        metadata: dict | None = None,
        world_model_init: WorldModelInit | None = None,
    ) -> None:
        if resume is not None and world_model_init is not None:
            raise ValueError("a resumed session goes on with its checkpoint's world model")
        self.config = config
        self.channel = channel or FeedbackChannel()
        self.teachers = TeacherHub()  # scripted teachers over /ws/teacher; answers apply to the next step
        torch.manual_seed(config.seed)
        self.env = make_env(config.env, episode_steps=config.episode_steps)
        self.action_dim = self.env.action_dim
        self.controls = Controls(config.env, config.method, self.action_dim)
        # stages (studio.envs.stages): the teacher's Next stage button moves on, between two episodes
        self.curriculum: Curriculum | None = None
        self.stage = 0
        self.stage_start = 0  # the step the current stage began after (scripted teachers' decay starts there)
        self._next_stage_requested = False
        if config.curriculum is not None:
            self.curriculum = curriculum_for(self.env, config.curriculum.stages)
            self._remake_env()
        self.network = Network(config.model, self.action_dim, *stage_heads(self.curriculum, config.curriculum))
        if world_model_init is not None:  # before the learner thread copies the network
            world_model_init.apply(self.network, env=config.env)
        self.actor = Actor(self.network, memory=config.model.actor_memory, window=config.world_model.sequence_length)
        self.learner = LearnerThread(
            network=self.network,
            method=config.method,
            world_model=config.world_model,
            dcoach=config.dcoach,
            imitation=config.imitation,
            seed=config.seed,
        )
        self.history = History(config.world_model.sequence_length, self.action_dim)
        self.milestones = MilestoneTracker(config.env, config.hz)  # the page's "it has learned" sign
        self.prediction_quality: dict | None = None  # the last finished episode's (PredictionQuality)
        self._quality = PredictionQuality(reconstructs=config.model.arch == "mless")
        if resume is None:
            self.id = new_session_id(config.env, config.method)
            self.folder = Path(config.sessions_dir) / self.id
            self.recorder = Recorder(
                self.folder,
                session_metadata(
                    config,
                    self.id,
                    world_model_init=world_model_init,
                    stages=[self._stage_record(0)] if self.curriculum else None,
                    extra=metadata,
                ),
            )
        else:
            self.folder, self.id = Path(resume), Path(resume).name
            self.recorder = Recorder(self.folder, read_metadata(self.folder), resume=True)
        self.log = SessionLog(self.recorder, action_dim=self.action_dim, record_predictions=config.record_predictions)
        self.checkpoint_path = self.folder / "checkpoints"
        self.learner.on_publish = lambda version, step, wall: self.recorder.event(
            {"type": "weights", "version": version, "step": step, "wall": wall}
        )
        self.episodes: list[EpisodeSummary] = []
        self.undos: list[dict] = []  # the undos of this process (episode, from_step, to_step): the page marks them
        self.evaluations: list[dict] = []  # a real-time session evaluates on request, as episodes
        self.finished = threading.Event()  # never set: a real-time session runs until it is closed
        self.resumed_from: int | None = None
        self.step = 0
        self.episode = 0
        self._snapshot_version = 0
        self._running = threading.Event()
        if start_running:
            self._running.set()
        self._stop = threading.Event()
        self._evaluate_next = False
        self._reset_requested = False
        self._taught = 0.0
        self.view_changed = threading.Event()  # set at every new View: the UI publishes each step once
        if resume is not None:
            self._continue()
        self._start_episode(evaluating=False)
        self.learner.start()
        self.loop_priority = "normal"  # what the control loop's scheduling got ("realtime" once SCHED_FIFO took)
        self._thread = threading.Thread(target=self._loop, name="control-loop", daemon=True)
        self._thread.start()

    # -- controls (any thread; O(1)) --------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._running.is_set()

    @property
    def waiting_for_teacher(self) -> bool:  # the loop keeps its clock, teacher or none
        return False

    def set_running(self, running: bool) -> None:
        (self._running.set if running else self._running.clear)()
        self.recorder.event({"type": "run" if running else "pause", "wall": time.time(), "step": self.step})

    def answer(self, step: int, latest: dict, **given) -> None:
        """A scripted teacher's answer, for the next step the loop takes (``Session.answer``)."""
        current = latest["step"]
        if step <= current - ANSWER_WINDOW:
            raise AnswerRefused(f"step {step} is too old (the latest step is {current}; answers apply to the next step taken)")
        if latest.get("evaluating") or (given["h"] is None and given["action"] is None):
            return  # an evaluation episode (the policy acts alone) or silence: nothing to apply
        self.channel.submit_next(**given)

    def course(self) -> None:  # real time runs until it is closed
        return None

    def reset_episode(self) -> None:
        self._reset_requested = True

    def next_stage(self) -> bool:
        """End this episode; the next one begins the next stage. False where there is none."""
        if self.curriculum is None or self.stage + 1 >= len(self.curriculum.stages):
            return False
        self._next_stage_requested = True
        self._reset_requested = True
        return True

    @property
    def stage_info(self) -> dict | None:
        """The current stage for the page and /api/status: its name, index, what it teaches."""
        return None if self.curriculum is None else self.curriculum.info(self.stage)

    def _stage_record(self, index: int) -> dict:
        return {**self.curriculum.stages[index].record(), "start_step": self.step if index else 0}

    def _remake_env(self) -> None:
        """The env with the current stage's options (the control loop's thread, between episodes)."""
        self.env.close()
        self.env = make_env(
            self.config.env, episode_steps=self.config.episode_steps, options=self.curriculum.stages[self.stage].env_options
        )

    def _enter_next_stage(self) -> None:
        keep = self.config.curriculum.keep
        options = self.curriculum.stages[self.stage].env_options
        self.stage += 1
        self.stage_start = self.step
        reset = self.config.curriculum.world_model == "reset"
        seed = int(np.random.SeedSequence([self.config.seed, 4, self.stage]).generate_state(1)[0]) if reset else None
        self.learner.send(StageSwitch(self.stage, keep, seed))
        if self.curriculum.stages[self.stage].env_options != options:
            self._remake_env()
        self.log.stage_begun(self._stage_record(self.stage), index=self.stage, step=self.step)

    def undo(self, seconds: float = UNDO_SECONDS, *, client: str = "page") -> int | None:
        """Take back the corrections of the last ``seconds`` (a person's "that was wrong"): the learner
        withdraws them from its buffer and sets the policy back to its weights from before them
        (``Learner.withdraw``). The record keeps every step; an ``undo`` event marks the steps taken
        back, and a ``withdrawn`` event says what the learner did. The first step taken back."""
        if not 0 < seconds <= MAX_UNDO_SECONDS:
            raise ValueError(f"undo reaches back 0-{MAX_UNDO_SECONDS:g} s, got {seconds}")
        to_step = self.step
        from_step = max(1, to_step - round(seconds * self.config.hz) + 1)
        self.recorder.event(
            {
                "type": "undo",
                "client": client,
                "from_step": from_step,
                "to_step": to_step,
                "seconds": seconds,
                "wall": time.time(),
                "episode": self.episode,
            }
        )
        self.undos.append({"episode": self.episode, "from_step": from_step, "to_step": to_step})

        def reply(done: dict) -> None:  # the learner thread, once it has withdrawn them
            self.recorder.event({"type": "withdrawn", "from_step": from_step, "to_step": to_step, **done, "wall": time.time()})

        self.learner.send(Withdraw(from_step, reply))
        return from_step

    def evaluate(self) -> None:
        """End this episode; the next one is the policy alone (nothing learns)."""
        self._evaluate_next = True
        self._reset_requested = True

    @property
    def error(self) -> str | None:
        return self.learner.error or self.recorder.error

    def close(self, status: str = "complete") -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        self.learner.send(Checkpoint(self.checkpoint_path))  # handled after every step sent before it
        self.learner.stop()
        self.recorder.close(status)
        self.env.close()

    # -- the control loop ------------------------------------------------------------------
    def _loop(self) -> None:
        if self.config.loop_priority == "realtime":
            self.loop_priority = realtime_thread_priority()
        self.recorder.event({"type": "loop_priority", "got": self.loop_priority, "asked": self.config.loop_priority, "wall": time.time()})
        period = 1.0 / self.config.hz
        deadline = time.monotonic()
        while not self._stop.is_set():
            deadline += period
            if self._running.is_set():
                try:
                    self._tick()
                except Exception as exc:  # the env itself failed: stop stepping, keep what is recorded
                    self.learner.error = f"control loop stopped: {type(exc).__name__}: {exc}"
                    self._running.clear()
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -period:  # far behind (a stall): start a fresh schedule, never burst
                deadline = time.monotonic()

    def _start_episode(self, *, evaluating: bool) -> None:
        obs, info = self.env.reset(seed=self.config.seed * 100_003 + self.episode)
        self.episode += 1
        self.evaluating = evaluating
        self.actor.reset()
        self.history.reset(obs)
        self.obs = obs
        self.state = info["state"]
        self.episode_return, self.episode_step, self.episode_feedback = 0.0, 0, 0
        self.episode_started = time.time()
        self._quality = PredictionQuality(reconstructs=self.config.model.arch == "mless")
        if not evaluating:
            self.learner.send(EpisodeStart(obs))
        context = teacher_context(self.env) if self.config.allow_scripted_teacher else None
        self.teachers.announce({"type": "episode", "episode": self.episode, "evaluating": evaluating, "context": context})
        self.view = View(
            self.step,
            self.episode,
            0,
            evaluating,
            self.running,
            self.env.last_frame,
            obs,
            None,
            np.zeros(self.action_dim, np.float32),
            np.zeros(self.action_dim, np.float32),
            None,
            self._taught,
        )

    def _end_episode(self) -> None:
        summary = EpisodeSummary(self.episode, self.evaluating, self.episode_return, self.episode_step, self.episode_feedback, self.step)
        self.episodes.append(summary)
        # the world model's next-frame error on this episode's frames, beside copying the frame: an
        # evaluation episode's frames are held out; a training episode's are new to it as they come
        self.prediction_quality = {**self._quality.losses(), "episode": self.episode, "evaluation": self.evaluating}
        self.learner.send(EpisodeEnd(train=not self.evaluating))
        if not self.evaluating:
            self.learner.send(Checkpoint(self.checkpoint_path))
        self.log.episode_end(summary, time.time() - self.episode_started)

    def _continue(self) -> None:
        """Pick up a recorded session: counters and curves from its folder, the learner from its
        checkpoint (the steps after the last checkpoint are kept on disk but not relearned)."""
        steps = read_columns(self.folder, ("step", "episode", "eval"))
        if len(steps["step"]):
            self.step, self.episode = int(steps["step"].max()), int(steps["episode"].max())
            self._taught = float(np.sum(~steps["eval"].astype(bool))) / self.config.hz
        for row in read_episode_rows(self.folder):
            self.episodes.append(
                EpisodeSummary(
                    row["episode"],
                    bool(row["eval"]),
                    row["return"],
                    row["length"],
                    row["feedback_steps"],
                    row["first_step"] + row["length"] - 1,
                )
            )
        checkpoint.remove_partial(self.checkpoint_path)
        restored = checkpoint.latest(self.checkpoint_path) is not None
        if restored:
            self.learner.restore(self.checkpoint_path)
            self.network.load_state_dict(self.learner.network.state_dict())
            if self.curriculum is not None and self.learner.learner.stage != self.stage:  # the stage it had reached
                self.stage = self.learner.learner.stage
                self._remake_env()
                begun = [s.get("start_step") for s in self.recorder.metadata.get("stages", [])]
                self.stage_start = int(begun[self.stage] or 0) if self.stage < len(begun) else 0
        # steps that happened but were lost with the crash's last second keep their numbers: the
        # count goes on after the latest step anything recorded (steps, episodes, the checkpoint)
        if self.episodes:
            self.step = max(self.step, self.episodes[-1].end_step)
            self.episode = max(self.episode, self.episodes[-1].episode)
        if restored:
            self.step = max(self.step, self.learner.handled_step)
        self.resumed_from = self.step
        self.recorder.event(
            {
                "type": "resume",
                "wall": time.time(),
                "step": self.step,
                "episode": self.episode,
                "checkpoint": restored,
                "checkpoint_step": self.learner.handled_step if restored else None,
            }
        )

    def _late(self, feedback: Feedback | None, correction: Correction) -> Correction:
        """A person's press or button judges the step ``press_reaction`` seconds before the one it
        reaches; a scripted answer names its step (the rule's own reaction_steps)."""
        if feedback is None or feedback.source not in PRESS_SOURCES:
            return correction
        return correction._replace(late=int(round(self.config.press_reaction * self.config.hz)))

    def _load_snapshot(self) -> None:
        published = self.learner.snapshot(self._snapshot_version)
        if published is not None:
            self._snapshot_version, state = published
            # the snapshot's tensors are the learner's fresh copies, never written again: the actor
            # takes them as they are (no 13 MB copy inside the control step)
            self.network.load_state_dict(state, assign=True)

    def _tick(self) -> None:
        if self._reset_requested:
            self._reset_requested = False
            if self.episode_step > 0:
                self._end_episode()
            if self._next_stage_requested:
                self._next_stage_requested = False
                self._enter_next_stage()
            evaluating, self._evaluate_next = self._evaluate_next, False
            self._start_episode(evaluating=evaluating)
        self._load_snapshot()
        self.step += 1
        t_wall = time.time()
        obs, scene = self.obs, self.env.last_frame
        agent_action = self.actor.act(obs)
        taught = None
        if self.curriculum is not None:
            agent_action, taught = self.curriculum.apply(agent_action, self.stage), self.curriculum.taught(self.stage)
        if self.teachers.count():
            self.teachers.announce(
                step_message(
                    self.step,
                    self.episode,
                    self.episode_step,
                    agent_action,
                    self.evaluating,
                    obs,
                    self.state if self.config.allow_scripted_teacher else None,
                    taught,
                    self.stage_start,
                )
            )
        feedback = self.channel.take(self.step)
        t_take = time.time()  # the moment this step's feedback was decided
        if self.evaluating:
            feedback = None  # the policy acts alone
        decided = decide(
            step=self.step,
            agent_action=agent_action,
            history=self.history,
            driver=self.learner.driver,
            correction=self._late(feedback, interpret(feedback, method=self.config.method, action_dim=self.action_dim)),
            taught=taught,
        )
        correction, executed, gave = decided.correction, decided.executed, decided.corrects
        predicted = self.actor.commit(executed, predict=True)
        next_obs, reward, terminated, truncated, info = self.env.step(executed)
        t_applied = time.time()
        if predicted is not None:
            self._quality.add(obs, predicted, next_obs)
        self.history.push(executed, next_obs)
        if not self.evaluating:
            self.learner.send(StepMessage(decided.policy_step, executed, next_obs))
            self._taught += 1.0 / self.config.hz
        self.log.step(
            step=self.step,
            episode=self.episode,
            t=self.episode_step,
            wall=t_wall,
            evaluating=self.evaluating,
            obs=obs,
            predicted=predicted,
            agent_action=agent_action,
            executed=executed,
            correction=correction,
            feedback=feedback,
            gave=gave,
            reward=reward,
            state=self.state,
            stage=self.curriculum.stages[self.stage].name if self.curriculum else None,
            t_take=t_take,
            t_frame=t_applied,
        )
        self.state = info["state"]
        self.milestones.step(self.state, gave, self.episode, self.step)
        self.episode_step += 1
        self.episode_return += reward
        self.episode_feedback += int(gave)
        self.obs = next_obs
        self.view = View(
            self.step,
            self.episode,
            self.episode_step,
            self.evaluating,
            True,
            scene,
            obs,
            predicted,
            agent_action,
            np.asarray(executed, np.float32),
            feedback if gave else None,
            self._taught,
        )
        self.view_changed.set()
        if terminated or truncated:
            self.log.terminal(self.episode, next_obs, terminated=terminated, truncated=truncated)
            self._end_episode()
            self._start_episode(evaluating=False)
