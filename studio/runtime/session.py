"""One teaching session of `studio serve`: env, actor, control loop, learner thread and recorder.

    FeedbackChannel --take(step)--> control loop (fixed-rate clock; owns env + the actor's network)
        act -> (D-COACH h | HG-DAgger takeover) -> predicted frame -> env.step -> publish a View
        -> StepMessage to the learner thread, a step record to the recorder
    learner thread -> weight snapshots -> loaded by the control loop between steps

The control loop never waits for learning. ``View`` is what the UI reads: the latest frames,
counters and curves, replaced (never mutated) every step.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch

from studio.buffers import History
from studio.config import ServeConfig
from studio.envs import make_env
from studio.envs.stages import Curriculum, curriculum_for, mask_feedback
from studio.model import Actor, Network
from studio.runtime import checkpoint
from studio.runtime.feedback import Feedback, FeedbackChannel
from studio.runtime.learner_thread import Checkpoint, EpisodeEnd, EpisodeStart, LearnerThread, StageSwitch, StepMessage
from studio.runtime.teachers import TeacherHub
from studio.teachers.mirror import teacher_context
from studio.learners import PolicyStep
from studio.learners.world_model import PredictionQuality
from studio.runtime.milestones import MilestoneTracker
from studio.sessions import Recorder, new_session_id
from studio.sessions.catalog import read_columns, read_episode_rows, read_metadata

PERIODS_KEPT = 20 * 60 * 15  # control-loop periods kept for the benchmark (15 minutes at 20 Hz)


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
    episode: int
    evaluation: bool
    ret: float
    length: int
    feedback_steps: int
    end_step: int


class TeachingSession:
    """A session from creation to ``close()``.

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

    def __init__(self, config: ServeConfig, channel: FeedbackChannel | None = None, *, start_running: bool = True,
                 resume: Path | None = None, metadata: dict | None = None, world_model_init=None) -> None:
        if resume is not None and world_model_init is not None:
            raise ValueError("a resumed session goes on with its checkpoint's world model")
        self.config = config
        self.channel = channel or FeedbackChannel()
        self.teachers = TeacherHub()  # scripted teachers over /ws/teacher; answers apply to the next step
        torch.manual_seed(config.seed)
        self.env = make_env(config.env, episode_steps=config.episode_steps)
        self.action_dim = self.env.action_dim
        # stages (studio.envs.stages): the teacher's Next stage button moves on, between two episodes
        self.curriculum: Curriculum | None = None
        self.stage = 0
        self._next_stage_requested = False
        if config.curriculum is not None:
            self.curriculum = curriculum_for(self.env, config.curriculum.stages)
            self._remake_env()
        self.network = Network(config.model, self.action_dim, self.curriculum.heads if self.curriculum else None)
        if world_model_init is not None:  # before the learner thread copies the network
            world_model_init.apply(self.network, env=config.env)
        self.actor = Actor(self.network, memory=config.model.actor_memory, window=config.world_model.sequence_length)
        self.learner = LearnerThread(network=self.network, method=config.method, world_model=config.world_model,
                                     dcoach=config.dcoach, imitation=config.imitation, seed=config.seed)
        self.history = History(config.world_model.sequence_length, self.action_dim)
        self.milestones = MilestoneTracker(config.env, config.hz)  # the page's "it has learned" sign
        self.prediction_quality: dict | None = None  # the last finished episode's (PredictionQuality)
        self._quality = PredictionQuality(reconstructs=config.model.arch == "mless")
        if resume is None:
            self.id = new_session_id(config.env, config.method)
            self.folder = Path(config.sessions_dir) / self.id
            self.recorder = Recorder(self.folder, {
                "id": self.id, "env": config.env, "method": config.method, "participant": config.participant,
                "config": config.to_dict(), "versions": _versions(),
                "world_model_init": world_model_init.record() if world_model_init is not None else None,
                **({"stages": [self._stage_record(0)]} if self.curriculum else {}), **(metadata or {}),
            })
        else:
            self.folder, self.id = Path(resume), Path(resume).name
            self.recorder = Recorder(self.folder, read_metadata(self.folder), resume=True)
        self.checkpoint_path = self.folder / "checkpoints"
        self.learner.on_publish = lambda version, step, wall: self.recorder.event(
            {"type": "weights", "version": version, "step": step, "wall": wall})
        self.episodes: list[EpisodeSummary] = []
        self.periods: deque = deque(maxlen=PERIODS_KEPT)
        self.applied: deque = deque(maxlen=100_000)  # (t_client ms, t_server s, t_step s, step) per applied feedback
        self.step = 0
        self.episode = 0
        self._snapshot_version = 0
        self._running = threading.Event()
        if start_running:
            self._running.set()
        self._stop = threading.Event()
        self._evaluate_next = False
        self._reset_requested = False
        self._lock = threading.Lock()
        self._taught = 0.0
        self.view_changed = threading.Event()  # set at every new View: the UI publishes each step once
        if resume is not None:
            self._continue()
        self._start_episode(evaluating=False)
        self.learner.start()
        self._thread = threading.Thread(target=self._loop, name="control-loop", daemon=True)
        self._thread.start()

    # -- controls (any thread; O(1)) --------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._running.is_set()

    def set_running(self, running: bool) -> None:
        (self._running.set if running else self._running.clear)()
        self.recorder.event({"type": "run" if running else "pause", "wall": time.time(), "step": self.step})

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
        self.env = make_env(self.config.env, episode_steps=self.config.episode_steps,
                            options=self.curriculum.stages[self.stage].env_options)

    def _enter_next_stage(self) -> None:
        keep = self.config.curriculum.keep
        options = self.curriculum.stages[self.stage].env_options
        self.stage += 1
        reset = self.config.curriculum.world_model == "reset"
        seed = int(np.random.SeedSequence([self.config.seed, 4, self.stage]).generate_state(1)[0]) if reset else None
        self.learner.inbox.put(StageSwitch(self.stage, keep, seed))
        if self.curriculum.stages[self.stage].env_options != options:
            self._remake_env()
        records = list(self.recorder.metadata.get("stages", [])) + [self._stage_record(self.stage)]
        self.recorder.update_metadata({"stages": records})
        self.recorder.event({"type": "stage", "stage": self.curriculum.stages[self.stage].name, "index": self.stage,
                             "step": self.step, "wall": time.time()})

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
        self.learner.inbox.put(Checkpoint(self.checkpoint_path))  # handled after every step sent before it
        self.learner.stop()
        self.recorder.close(status)
        self.env.close()

    # -- the control loop ------------------------------------------------------------------
    def _loop(self) -> None:
        period = 1.0 / self.config.hz
        deadline = time.monotonic()
        last_tick = None
        while not self._stop.is_set():
            deadline += period
            now = time.monotonic()
            if self._running.is_set():
                if last_tick is not None:
                    self.periods.append(now - last_tick)
                last_tick = now
                try:
                    self._tick()
                except Exception as exc:  # the env itself failed: stop stepping, keep what is recorded
                    self.learner.error = f"control loop stopped: {type(exc).__name__}: {exc}"
                    self._running.clear()
            else:
                last_tick = None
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
            self.learner.inbox.put(EpisodeStart(obs))
        context = teacher_context(self.env) if self.config.allow_scripted_teacher else None
        self.teachers.announce({"type": "episode", "episode": self.episode, "evaluating": evaluating, "context": context})
        self.view = View(self.step, self.episode, 0, evaluating, self.running, self.env.last_frame, obs, None,
                         np.zeros(self.action_dim, np.float32), np.zeros(self.action_dim, np.float32), None, self._taught)

    def _end_episode(self) -> None:
        summary = EpisodeSummary(self.episode, self.evaluating, self.episode_return, self.episode_step,
                                 self.episode_feedback, self.step)
        self.episodes.append(summary)
        # the world model's next-frame error on this episode's frames, beside copying the frame: an
        # evaluation episode's frames are held out; a training episode's are new to it as they come
        self.prediction_quality = {**self._quality.losses(), "episode": self.episode, "evaluation": self.evaluating}
        self.learner.inbox.put(EpisodeEnd(train=not self.evaluating))
        if not self.evaluating:
            self.learner.inbox.put(Checkpoint(self.checkpoint_path))
        self.recorder.episode(episode_row(summary, time.time() - self.episode_started))

    def _continue(self) -> None:
        """Pick up a recorded session: counters and curves from its folder, the learner from its
        checkpoint (the steps after the last checkpoint are kept on disk but not relearned)."""
        steps = read_columns(self.folder, ("step", "episode", "eval"))
        if len(steps["step"]):
            self.step, self.episode = int(steps["step"].max()), int(steps["episode"].max())
            self._taught = float(np.sum(~steps["eval"].astype(bool))) / self.config.hz
        for row in read_episode_rows(self.folder):
            self.episodes.append(EpisodeSummary(row["episode"], bool(row["eval"]), row["return"], row["length"],
                                                row["feedback_steps"], row["first_step"] + row["length"] - 1))
        checkpoint.remove_partial(self.checkpoint_path)
        restored = checkpoint.latest(self.checkpoint_path) is not None
        if restored:
            self.learner.restore(self.checkpoint_path)
            self.network.load_state_dict(self.learner.network.state_dict())
            if self.curriculum is not None and self.learner.learner.stage != self.stage:  # the stage it had reached
                self.stage = self.learner.learner.stage
                self._remake_env()
        # steps that happened but were lost with the crash's last second keep their numbers: the
        # count goes on after the latest step anything recorded (steps, episodes, the checkpoint)
        if self.episodes:
            self.step = max(self.step, self.episodes[-1].end_step)
            self.episode = max(self.episode, self.episodes[-1].episode)
        if restored:
            self.step = max(self.step, self.learner.handled_step)
        self.resumed_from = self.step
        self.recorder.event({"type": "resume", "wall": time.time(), "step": self.step, "episode": self.episode,
                             "checkpoint": restored, "checkpoint_step": self.learner.handled_step if restored else None})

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
            self.teachers.announce(step_message(self.step, self.episode, self.episode_step, agent_action, self.evaluating, obs,
                                                self.state if self.config.allow_scripted_teacher else None, taught))
        feedback = self.channel.take(self.step)
        t_take = time.time()  # the moment this step's feedback was decided
        if self.evaluating:
            feedback = None  # the policy acts alone
        h, teacher_action = self._interpret(feedback)
        if taught is not None:  # the keys of dims this stage does not teach do nothing
            h, teacher_action = mask_feedback(h, teacher_action, taught, agent_action)
        executed = self.learner.learner.executed_action(agent_action, teacher_action, self.step)
        frames, actions, valid = self.history.snapshot()
        predicted = self.actor.commit(executed, predict=True)
        next_obs, reward, terminated, truncated, info = self.env.step(executed)
        t_applied = time.time()
        if predicted is not None:
            self._quality.add(obs, predicted, next_obs)
        self.history.push(executed, next_obs)
        gave = teacher_action is not None or bool(np.any(h != 0))
        policy_step = None
        if not self.evaluating:
            policy_step = PolicyStep(frames, actions, valid, agent_action, h, self.step, teacher_action)
            if gave:
                self.learner.corrections_sent += 1  # before the put: the learner never sees fewer sent than handled
            self.learner.inbox.put(StepMessage(policy_step, executed, next_obs))
            self.learner.sent_step = self.step
            self._taught += 1.0 / self.config.hz
        if feedback is not None:
            self.applied.append((feedback.t_client, feedback.t_server, t_take, self.step))
            self.recorder.event({"type": "applied", "step": self.step, "source": feedback.source,
                                 "client": feedback.client, "control": feedback.control,
                                 "t_client": feedback.t_client, "t_server": feedback.t_server,
                                 "t_step": t_take, "t_frame": t_applied, "used": gave})
        self.recorder.step({
            "step": self.step, "episode": self.episode, "t": self.episode_step, "wall": t_wall,
            "eval": self.evaluating, "obs": _to_uint8(obs),
            "predicted": _to_uint8(predicted) if self.config.record_predictions and predicted is not None
            else np.zeros((1, 1), np.uint8),
            "agent_action": agent_action, "executed_action": np.asarray(executed, np.float32),
            "h": h, "teacher_action": teacher_action if teacher_action is not None else np.full(self.action_dim, np.nan, np.float32),
            "source": feedback.source if feedback is not None and gave else "",
            "client": feedback.client if feedback is not None and gave else "",
            "teacher_erred": bool(feedback is not None and gave and feedback.erred),
            "reward": reward, "state": self.state,
            **({"stage": self.curriculum.stages[self.stage].name} if self.curriculum else {}),
        })
        self.state = info["state"]
        self.milestones.step(self.state, gave, self.episode, self.step)
        self.episode_step += 1
        self.episode_return += reward
        self.episode_feedback += int(gave)
        self.obs = next_obs
        self.view = View(self.step, self.episode, self.episode_step, self.evaluating, True, scene, obs, predicted,
                         agent_action, np.asarray(executed, np.float32), feedback if gave else None, self._taught)
        self.view_changed.set()
        if terminated or truncated:
            self.recorder.terminal(self.episode, _to_uint8(next_obs), terminated=terminated, truncated=truncated)
            self._end_episode()
            self._start_episode(evaluating=False)

    def _interpret(self, feedback: Feedback | None) -> tuple[np.ndarray, np.ndarray | None]:
        """D-COACH reads h, HG-DAgger an action; anything else (or the wrong size) is ignored."""
        h = np.zeros(self.action_dim, np.float32)
        if feedback is None:
            return h, None
        if self.config.method == "dcoach" and feedback.h is not None and feedback.h.shape == (self.action_dim,):
            return np.clip(np.sign(feedback.h), -1, 1).astype(np.float32), None
        if self.config.method != "dcoach" and feedback.action is not None and feedback.action.shape == (self.action_dim,):
            return h, np.clip(feedback.action, -1, 1).astype(np.float32)
        return h, None


def episode_row(summary: EpisodeSummary, duration: float) -> dict:
    """A row of episodes.csv."""
    return {"episode": summary.episode, "eval": int(summary.evaluation), "return": round(summary.ret, 4),
            "length": summary.length, "feedback_steps": summary.feedback_steps,
            "first_step": summary.end_step - summary.length + 1, "duration_s": round(duration, 3),
            "wall_end": round(time.time(), 3)}


def step_message(step: int, episode: int, episode_step: int, agent_action: np.ndarray, evaluating: bool,
                 obs: np.ndarray, state: np.ndarray | None, taught: np.ndarray | None = None) -> dict:
    """A step's announcement to the scripted teachers (``/ws/teacher``). ``obs`` travels under a
    private key: the API encodes it as a PNG only for a client that asked for it. ``taught``: with
    stages, which dims the current stage teaches (a teacher corrects only those)."""
    message = {"type": "step", "step": step, "episode": episode, "t": episode_step,
               "agent_action": [float(a) for a in agent_action], "evaluating": evaluating, "_obs": obs}
    if state is not None:
        message["state"] = [float(v) for v in state]
    if taught is not None:
        message["taught"] = [bool(t) for t in taught]
    return message


def _to_uint8(frame: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(np.asarray(frame) * 255.0), 0, 255).astype(np.uint8)


def _versions() -> dict:
    import gymnasium
    import viser

    import studio

    return {"studio": getattr(studio, "__version__", "0"), "torch": torch.__version__,
            "gymnasium": gymnasium.__version__, "viser": viser.__version__, "numpy": np.__version__}


def finite(value: float) -> float | None:
    return value if math.isfinite(value) else None
