"""The learner thread of `studio serve`: owns the training network and its optimisers.

It drains the control loop's step records (each one a world-model transition and, in training
episodes, a PolicyStep for the learning rule), trains the world model continuously in between,
and publishes weight snapshots that the control loop's actor picks up between steps. If training
raises (a NaN loss, say), the thread records the error, stops learning and keeps draining, so the
control loop and the recorder go on.

Its time is split by ``studio.learners.schedule.TimeSplit``, the rule `studio simulate` models:
every correction's own update runs at once; replay updates run while the policy's share of the
recent time is at most ``WorldModelConfig.policy_share`` and the world model's recent rate is at
least ``WorldModelConfig.wm_floor`` iterations per step; the world model gets the rest. Replays
are also declined while the thread is more than MAX_BACKLOG_STEPS behind the control loop, so the
backlog stays bounded and a correction reaches the published weights within a fraction of a
second; at stop the backlog is drained without replays, so Ctrl-C ends a session in seconds.

In the key press -> learner update flow it is the last hop (the control loop's StepMessage -> the
learning rule -> published weights -> the actor, the step after); the env step -> browser frame
flow never waits for it. The sessions' ``learner`` (``protocol.LearnerView``) is read from it.
"""

from __future__ import annotations

import copy
import math
import queue
import threading
import time
import traceback
from collections import deque
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from studio.core.config import DCoachConfig, ImitationConfig, WorldModelConfig
from studio.core.threads import learner_torch_threads, lower_thread_priority
from studio.learners import PolicyStep, WorldModelTrainer, make_learner
from studio.learners.base import has_feedback
from studio.learners.schedule import OTHER, POLICY, WORLD_MODEL, TimeSplit
from studio.model import Network
from studio.model import files as checkpoint
from studio.model.files import CHECKPOINT_VERSION
from studio.runtime.step import Driver

# The learner runs at the same priority as the programs beside it: at nice 10 any other busy program
# (a second simulation, a video call) took nine tenths of the CPU from it. The control loop sleeps
# most of each period, so the kernel still wakes it ahead of the learner.
LEARNER_NICE = 0
MAX_BACKLOG_STEPS = 10  # 0.5 s at 20 Hz: beyond it, replays wait until the learner has caught up
PUBLISH_SECONDS = 0.1  # at most 10 weight snapshots a second reach the actor
LOSS_EVERY = 10  # world-model iterations per point of the loss curve


def _clock() -> tuple[float, float]:
    """Now, as (wall seconds, this thread's CPU seconds)."""
    return time.perf_counter(), time.thread_time()


class LearnerError(RuntimeError):
    pass


class StepMessage(NamedTuple):
    policy_step: PolicyStep | None  # None: nothing for the learning rule (evaluation episodes)
    action: np.ndarray  # the executed action
    next_obs: np.ndarray


class EpisodeStart(NamedTuple):
    obs: np.ndarray


class EpisodeEnd(NamedTuple):
    train: bool


class StageSwitch(NamedTuple):
    """Stage ``stage`` begins (studio.envs.stages): its head learns from now on; the earlier heads are
    kept as ``keep`` says; ``reset_seed``: re-initialise the world model from that seed (None: carry it)."""

    stage: int
    keep: str
    reset_seed: int | None = None


class Withdraw(NamedTuple):
    """Undo: take back the corrections of step ``from_step`` on (``Learner.withdraw``); ``reply`` is
    called (from this thread) with what was done."""

    from_step: int
    reply: object = None


class Checkpoint(NamedTuple):
    """Write the learner's whole state (network, optimisers, buffers, counters) under ``path``
    (a ``studio.model.files`` checkpoint: a folder of generations)."""

    path: Path


# What the control loop sends the learner thread (``LearnerThread.send``), in the order it happens.
Message = StepMessage | EpisodeStart | EpisodeEnd | StageSwitch | Withdraw | Checkpoint


class CheckpointError(RuntimeError):
    pass


class LearnerThread:
    """Trains a private copy of ``network``; ``snapshot()`` gives the latest published weights.

    Args:
        network: the acting network; the thread trains a deep copy of it.
        method: the learning rule's name.
        world_model, dcoach, imitation: their configs.
        seed: seeds the samplers.
    """

    def __init__(
        self,
        *,
        network: Network,
        method: str,
        world_model: WorldModelConfig,
        dcoach: DCoachConfig,
        imitation: ImitationConfig,
        seed: int,
        on_publish=None,
    ) -> None:
        self.network = copy.deepcopy(network)
        self.trainer = WorldModelTrainer(network=self.network, config=world_model, rng=np.random.default_rng([seed, 1]))
        self.learner = make_learner(
            method,
            network=self.network,
            dcoach=dcoach,
            imitation=imitation,
            history=world_model.sequence_length,
            rng=np.random.default_rng([seed, 2]),
            feature_refresh=world_model.feature_refresh,
            rest_after=world_model.rest_after,
        )
        self.method = method
        self.driver = Driver.of(method, self.learner)  # who drives: the control loop's, never the rule itself
        self.split = TimeSplit(world_model.policy_share, wm_floor=world_model.wm_floor)
        self.learner.may_replay = self._may_replay
        self.learner.on_correction_fitted = self._correction_fitted
        self.on_publish = on_publish  # called with (version, handled step, wall time) after each publish
        self.sent_step = 0  # the last control-loop step sent to learn from (``send`` moves it)
        # steps with feedback sent (``send`` counts them) and handled (this thread): while
        # one waits, a world-model iteration stops between its passes to learn it
        self.corrections_sent = 0
        self.corrections_handled = 0
        self._held: deque = deque()  # messages taken out of the inbox mid-iteration, handled first after it
        self._interrupted = (0.0, 0.0)  # wall and CPU seconds of the running iteration spent on other messages
        self.seconds = {"world_model": 0.0, "policy": 0.0, "publish": 0.0, "idle": 0.0, "other": 0.0}
        # the thread's own CPU time by the same parts: wall less CPU is time spent waiting for a core or the GIL
        self.cpu_seconds = dict.fromkeys(self.seconds, 0.0)
        self._draining = False
        self._corrected = False  # a correction was learned since the last publish
        self.inbox: queue.Queue = queue.Queue()
        self.error: str | None = None
        self.checkpoint_error: str | None = None
        self.loss_curve: list[tuple[int, float]] = []  # (world-model iteration, mean loss)
        self.received: deque = deque(maxlen=100_000)  # (step, h, teacher action) of each policy step with feedback
        self.handled_step = 0  # the last control-loop step whose record the thread has handled
        self._loss_sum, self._loss_count = 0.0, 0
        self._lock = threading.Lock()
        self._snapshot: tuple[int, dict] | None = None
        self._copies: dict[str, tuple[object, torch.Tensor]] = {}  # name -> (its part's mark when copied, the copy)
        self._version = 0
        self._dirty = False
        self._last_publish = 0.0
        self._stop = threading.Event()
        self.learning = threading.Event()
        self.learning.set()
        self._thread = threading.Thread(target=self._run, name="learner", daemon=True)
        # checkpoints are pickled in the learner thread and written in this one, so a correction
        # never waits for the disk; only the newest waiting checkpoint is written
        self._to_write: tuple[Path, checkpoint.Prepared] | None = None
        self._write_wanted = threading.Condition()
        self._writing = False
        self._writer = threading.Thread(target=self._write_checkpoints, name="checkpoint-writer", daemon=True)

    def start(self) -> None:
        self._thread.start()
        self._writer.start()

    def send(self, message: Message) -> None:
        """Hand the thread a message (a step, an episode's start or end, a stage switch, a checkpoint):
        the control loop's one way in. A step to learn from moves ``sent_step``, and a correction is
        counted before it is queued, so the thread never sees fewer corrections sent than handled."""
        if isinstance(message, StepMessage) and message.policy_step is not None:
            if has_feedback(message.policy_step):
                self.corrections_sent += 1
            self.inbox.put(message)
            self.sent_step = message.policy_step.step
            return
        self.inbox.put(message)

    def stop(self) -> None:
        """Stop after handling what the control loop sent (a final checkpoint included, on disk)."""
        self._stop.set()
        self._thread.join(timeout=60)
        with self._write_wanted:
            self._write_wanted.notify()
        self._writer.join(timeout=60)

    def wait_checkpoints(self, timeout: float = 30.0) -> bool:
        """Wait until every checkpoint handled so far is on disk; False if it did not happen in time."""
        deadline = time.monotonic() + timeout
        with self._write_wanted:
            while self._to_write is not None or self._writing:
                left = deadline - time.monotonic()
                if left <= 0 or not self._writer.is_alive():
                    return False
                self._write_wanted.wait(min(left, 0.1))
        return True

    def _write_checkpoints(self) -> None:
        while True:
            with self._write_wanted:
                while self._to_write is None and not (self._stop.is_set() and not self._thread.is_alive()):
                    self._write_wanted.wait(0.5)
                if self._to_write is None:
                    return  # the learner has stopped and everything it handed over is written
                (path, prepared), self._to_write = self._to_write, None
                self._writing = True
            try:
                prepared.write(path)
                self.checkpoint_error = None
            except Exception as exc:  # a full disk: learning goes on, the UI says the checkpoint failed
                self.checkpoint_error = f"checkpoint failed: {type(exc).__name__}: {exc}"
            finally:
                with self._write_wanted:
                    self._writing = False
                    self._write_wanted.notify_all()

    def restore(self, path: Path) -> None:
        """Take the newest complete state a ``Checkpoint`` wrote under ``path`` (before ``start``)."""
        folder = checkpoint.latest(path)
        if folder is None:
            raise CheckpointError(f"{path} holds no complete checkpoint")
        try:
            state = checkpoint.load(folder)  # our own files, in the session folder
        except Exception as exc:  # a truncated or foreign file
            raise CheckpointError(f"{folder} cannot be read: {type(exc).__name__}: {exc}") from None
        if not isinstance(state, dict) or state.get("version") != CHECKPOINT_VERSION:
            raise CheckpointError(f"{path} is not a studio learner checkpoint (version {CHECKPOINT_VERSION})")
        self.network, self.trainer, self.learner = state["network"], state["trainer"], state["learner"]
        self.driver = Driver.of(self.method, self.learner)
        self.loss_curve = state["loss_curve"]
        self.handled_step = self.sent_step = state["handled_step"]
        self.learner.may_replay = self._may_replay
        self.learner.on_correction_fitted = self._correction_fitted
        self.learner.world_model_version = self.trainer.iterations
        self._copies.clear()
        self._dirty = True

    def _prepare(self) -> checkpoint.Prepared:
        return checkpoint.prepare(
            {
                "version": CHECKPOINT_VERSION,
                "network": self.network,
                "trainer": self.trainer,
                "learner": self.learner,
                "loss_curve": self.loss_curve,
                "handled_step": self.handled_step,
            }
        )

    @property
    def wm_iterations(self) -> int:
        return self.trainer.iterations

    @property
    def policy_updates(self) -> int:
        return self.learner.updates

    @property
    def backlog_steps(self) -> int:
        """Control-loop steps sent that the thread has not handled yet."""
        return max(0, self.sent_step - self.handled_step)

    def stats(self) -> dict:
        """Counters for /api/status and the benchmarks (read from any thread)."""
        return {
            "seconds": dict(self.seconds),
            "cpu_seconds": dict(self.cpu_seconds),
            "wm_iterations": self.trainer.iterations,
            "policy_updates": self.learner.updates,
            "features_computed": self.learner.features_computed,
            "update_seconds": self.learner.update_seconds,
            "feature_seconds": self.learner.feature_seconds,
            "dropped_replays": self.learner.replays_dropped,
            "resting": self.learner.resting,
            "rested_steps": self.learner.rested_steps,
            "backlog_steps": self.backlog_steps,
            "recent_policy_share": self._policy_share(),
            "recent_wm_rate": self.split.wm_rate(),
            "checkpoint_error": self.checkpoint_error,
        }

    def _policy_share(self) -> float:
        total = sum(self.split.recent.values())
        return self.split.recent[POLICY] / total if total > 0 else 0.0

    def _may_replay(self) -> bool:
        return not self._draining and self.backlog_steps <= MAX_BACKLOG_STEPS and self.split.may_replay()

    def _correction_fitted(self) -> None:
        """A correction's own update is in the weights: the actor gets them now, before the replays
        that follow it and any other step waiting in the inbox."""
        self._check(self.learner.last_loss, "policy")
        self._dirty = True
        self._publish(force=True)

    def _spent(self, kind: str, started: tuple[float, float], excluded: tuple[float, float] = (0.0, 0.0)) -> None:
        """Charge the time since ``started`` (``_clock()``), less ``excluded`` (wall, CPU), to ``kind``."""
        now, cpu = _clock()
        wall = now - started[0] - excluded[0]
        self.seconds[kind] += wall
        self.cpu_seconds[kind] += cpu - started[1] - excluded[1]
        self.split.charge({"policy": POLICY, "world_model": WORLD_MODEL}.get(kind, OTHER), wall, now)

    def snapshot(self, since: int) -> tuple[int, dict] | None:
        """The latest published weights if newer than version ``since``."""
        with self._lock:
            if self._snapshot is None or self._snapshot[0] <= since:
                return None
            return self._snapshot

    # -- the thread ----------------------------------------------------------------------
    def _run(self) -> None:
        torch.set_num_threads(learner_torch_threads())
        lower_thread_priority(LEARNER_NICE)
        while not self._stop.is_set():
            try:
                handled = self._drain(block=not self._can_train())
                if self._corrected:  # a correction's update reaches the actor now, not after the next iteration
                    self._publish(force=True)
                if self.error is None and self.learning.is_set() and self._can_train():
                    self._train_world_model()
                elif not handled:
                    continue
                self._publish()
            except Exception as exc:  # shown in the UI; the control loop and recorder go on
                self.error = f"{type(exc).__name__}: {exc}"
                traceback.print_exc()
        self._draining = True  # what the control loop sent before it stopped, the final checkpoint last; no replays
        try:
            self._drain(block=False)
            self._publish(force=True)
        except Exception as exc:
            self.error = f"{type(exc).__name__}: {exc}"
            traceback.print_exc()

    def _can_train(self) -> bool:
        """Whether the world model may train now: no error, learning on (not paused), enough frames, and
        not resting (the teacher quiet for --rest-after steps: the thread waits for messages instead)."""
        return self.error is None and self.learning.is_set() and self.trainer.ready() and not self.learner.resting

    def _drain(self, *, block: bool) -> bool:
        handled = False
        while True:
            waited = _clock()
            try:
                if self._held:
                    message = self._held.popleft()
                else:
                    message = self.inbox.get(timeout=0.02) if block and not handled else self.inbox.get_nowait()
            except queue.Empty:
                if block and not handled:
                    self._spent("idle", waited)
                return handled
            if block and not handled:
                self._spent("idle", waited)
            handled = True
            self._handle_timed(message, "policy" if isinstance(message, (StepMessage, EpisodeEnd)) else "other")

    def _handle_timed(self, message: Message, kind: str) -> None:
        """``_handle`` charged to ``kind``; a publish inside it (``_correction_fitted``) counts as publishing only."""
        started, published = _clock(), (self.seconds["publish"], self.cpu_seconds["publish"])
        self._handle(message)
        self._spent(kind, started, (self.seconds["publish"] - published[0], self.cpu_seconds["publish"] - published[1]))

    def _handle(self, message: Message) -> None:
        if isinstance(message, Checkpoint):
            if self.error is None:  # never overwrite a good checkpoint with a broken learner
                try:
                    prepared = self._prepare()
                except Exception as exc:
                    self.checkpoint_error = f"checkpoint failed: {type(exc).__name__}: {exc}"
                    return
                with self._write_wanted:
                    self._to_write = (message.path, prepared)
                    self._write_wanted.notify_all()
            return
        if isinstance(message, EpisodeStart):
            self.trainer.buffer.start_episode(message.obs)
            return
        if isinstance(message, Withdraw):
            done = self.learner.withdraw(message.from_step)
            self.received = deque(((s, h, a) for s, h, a in self.received if s < message.from_step), maxlen=self.received.maxlen)
            self._dirty = True
            self._publish(force=True)  # the actor acts on the set-back weights at once
            if message.reply is not None:
                message.reply(done)
            return
        if isinstance(message, StageSwitch):
            self.learner.enter_stage(message.stage, keep=message.keep)
            if message.reset_seed is not None:
                self.trainer.reinitialise(message.reset_seed)
                self._copies.clear()  # new weights at the same iteration count
            self.learner.world_model_version = self.trainer.iterations
            self._dirty = True
            self._publish(force=True)
            return
        if isinstance(message, EpisodeEnd):
            if message.train and self.error is None:
                updates = self.learner.updates
                self.learner.end_episode()
                if self.learner.updates != updates:
                    self._check(self.learner.last_loss, "policy")
                    self._dirty = True
            return
        self.trainer.buffer.add(message.action, message.next_obs)
        if self._can_train():  # a step the world model could have trained on: the floor's denominator
            self.split.count(time.perf_counter(), steps=1)
        step = message.policy_step
        if step is not None:
            self.handled_step = step.step
        if step is not None and has_feedback(step):
            self.received.append((step.step, step.h.copy(), step.teacher_action))
            self.corrections_handled += 1
        if message.policy_step is not None and self.error is None:
            updates = self.learner.updates
            self.learner.update(message.policy_step)
            if self.learner.updates != updates:
                self._check(self.learner.last_loss, "policy")
                self._dirty = True
                self._corrected |= has_feedback(message.policy_step)

    def _between_passes(self) -> None:
        """Inside a world-model iteration: learn the corrections already sent, with the steps before
        them, so a correction does not wait for the rest of the iteration. A checkpoint or an
        episode's end is left for after the iteration (``_held``)."""
        started = _clock()
        while self.corrections_sent > self.corrections_handled and not self._held:
            try:
                message = self.inbox.get_nowait()
            except queue.Empty:
                break
            if not isinstance(message, (StepMessage, EpisodeStart)):
                self._held.append(message)
                break
            self._handle_timed(message, "policy")
        if self._corrected:
            self._publish(force=True)
        now, cpu = _clock()
        self._interrupted = (self._interrupted[0] + now - started[0], self._interrupted[1] + cpu - started[1])

    def _train_world_model(self) -> None:
        started = _clock()
        self._interrupted = (0.0, 0.0)
        loss = self.trainer.train(1, between=self._between_passes)
        self._spent("world_model", started, self._interrupted)
        self.learner.world_model_version = self.trainer.iterations
        if loss is None:
            return
        self.split.count(time.perf_counter(), iterations=1)
        self._check(loss, "world-model")
        self._dirty = True
        self._loss_sum += loss
        self._loss_count += 1
        if self._loss_count == LOSS_EVERY:
            self.loss_curve.append((self.trainer.iterations, self._loss_sum / self._loss_count))
            self._loss_sum, self._loss_count = 0.0, 0

    @staticmethod
    def _check(loss: float, what: str) -> None:
        if not math.isfinite(loss):
            raise LearnerError(f"the {what} loss is {loss}; learning stopped (the session goes on and is recorded)")

    def _snapshot_state(self) -> dict:
        """A copy of the network's weights for the actor. A part whose weights have not changed since
        the last snapshot (the world model: no iteration since; the policy: no update since) keeps that
        snapshot's copies, so a correction's publish copies the policy and not the world model, and an
        iteration's the reverse. Snapshot tensors are never written, so two snapshots may share one."""
        marks = {"world_model": self.trainer.iterations, "policy": self.learner.updates}
        if self.network.policy_reaches_world_model:  # DPL: a policy update trains the encoder and LSTM too
            marks["world_model"] = (self.trainer.iterations, self.learner.updates)
        state = {}
        for name, tensor in self.network.state_dict().items():
            mark = marks["policy" if name.startswith("policy.") else "world_model"]
            cached = self._copies.get(name)
            if cached is None or cached[0] != mark:
                cached = self._copies[name] = (mark, tensor.detach().clone())
            state[name] = cached[1]
        return state

    def _publish(self, force: bool = False) -> None:
        now = time.monotonic()
        if not self._dirty or (now - self._last_publish < PUBLISH_SECONDS and not force):
            return
        started = _clock()
        with torch.no_grad():
            state = self._snapshot_state()
        with self._lock:
            self._version += 1
            self._snapshot = (self._version, state)
        self._dirty = self._corrected = False
        self._last_publish = now
        if self.on_publish is not None:
            self.on_publish(self._version, self.handled_step, time.time())
        self._spent("publish", started)
