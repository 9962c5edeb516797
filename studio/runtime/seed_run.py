"""One seed's training run, a step at a time: what `studio simulate` and a lockstep session run.

    main thread        obs --Actor--> a_t --teacher (the caller's)--> h_t or a_teacher --learner update
                        +-- env.step(executed action) -> o_{t+1} -> SequenceBuffer
                        (the executed action is the teacher's while HG-DAgger's teacher intervenes,
                        and DAgger's with probability beta; else the agent's)
                        every eval_every steps: the policy alone on fixed evaluation seeds
    world-model thread  trains a private copy of the world model, CHUNK steps' budget at a time,
                        on the records that existed when the chunk began; at each chunk boundary
                        the main thread waits for it and takes its weights

The two threads meet only at chunk boundaries, so a run is deterministic, and the world model's
weights reach the actor half a second late at most, as in `studio serve` where the learner thread
publishes snapshots. ``LearnerBudget`` spends serve's learner time (``LearnerCosts``) between the
policy and the world model, deterministically.
"""

from __future__ import annotations

import copy
import queue
import threading
import time
from collections import deque
from typing import NamedTuple

import numpy as np
import torch

from studio.core.config import SimulateConfig, WorldModelConfig
from studio.core.threads import keep_freed_memory
from studio.envs import ImageObservation, make_env
from studio.envs.stages import Curriculum, curriculum_for, stage_heads
from studio.learners import WorldModelTrainer, make_learner
from studio.learners.base import Correction
from studio.learners.buffers import History
from studio.learners.schedule import POLICY, WORLD_MODEL, TimeSplit
from studio.model import Network
from studio.results.curves import CONTROL_HZ
from studio.runtime.evaluation import evaluation_point, make_actor, preview_predictions
from studio.runtime.step import Driver, decide
from studio.runtime.world_model_io import WorldModelInit

CHUNK = 10  # steps between world-model weight hand-overs (0.5 s at 20 Hz)


class BackgroundWorldModel:
    """The world model trained in a second thread, in lockstep chunks, deterministically.

    The caller acts with ``network``; the trainer trains a private copy. ``submit()`` starts a
    chunk of iterations on the records stored so far; ``sync()`` waits for it and copies the
    copy's world-model weights into ``network``.

    Args:
        network: the acting network (its world-model weights are overwritten at each sync).
        config: the world model's training settings.
        rng: samples the training sequences.
    """

    def __init__(self, *, network: Network, config: WorldModelConfig, rng: np.random.Generator) -> None:
        self.network = network
        self.shadow = copy.deepcopy(network)
        self.trainer = WorldModelTrainer(network=self.shadow, config=config, rng=rng)
        self.buffer = self.trainer.buffer
        self._jobs: queue.Queue = queue.Queue()
        self._results: queue.Queue = queue.Queue()
        self._pending = False
        self._thread = threading.Thread(target=self._work, name="world-model", daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while (job := self._jobs.get()) is not None:
            try:
                iterations, upto, margin = job
                self._results.put(self.trainer.train(iterations, upto=upto, margin=margin))
            except BaseException as exc:  # handed to the main thread at the next sync
                self._results.put(exc)

    def submit(self, iterations: int, *, margin: int) -> None:
        """Train ``iterations`` while the caller goes on writing at most ``margin`` records."""
        if iterations > 0 and self.trainer.enabled:
            self._jobs.put((iterations, self.buffer.total, margin))
            self._pending = True

    def sync(self) -> None:
        if not self._pending:
            return
        self._pending = False
        result = self._results.get()
        if isinstance(result, BaseException):
            raise result
        if result is not None:
            with torch.no_grad():
                for acting, trained in zip(self.network.world_model_parameters(), self.shadow.world_model_parameters()):
                    acting.copy_(trained)

    def reinitialise(self, seed: int) -> None:
        """Wait for the chunk under way, then draw the world model afresh in both copies, with a new
        optimiser (``WorldModelTrainer.reinitialise``)."""
        self.sync()
        self.trainer.reinitialise(seed)
        with torch.no_grad():
            for acting, trained in zip(self.network.world_model_parameters(), self.shadow.world_model_parameters()):
                acting.copy_(trained)

    def close(self) -> None:
        self._jobs.put(None)
        self._thread.join()


class LearnerBudget:
    """`studio serve`'s learner time, modelled deterministically for simulate (``LearnerCosts``).

    Every CHUNK steps the learner earns ``chunk * ms_per_step``; what the policy spent since the
    last chunk (updates and recomputed features, at their table costs) is taken off, and the rest
    buys world-model iterations (a debt carries over). Replays are declined by the same
    ``TimeSplit`` rule the serve learner thread applies to its measured time. With a fixed
    ``updates_per_step`` the world model gets that rate instead and the policy is free.
    """

    def __init__(self, costs, wm_config: WorldModelConfig, learner, *, enabled: bool) -> None:
        self.costs, self.wm_config, self.learner, self.enabled = costs, wm_config, learner, enabled
        self.split = TimeSplit(wm_config.policy_share, wm_floor=wm_config.wm_floor)
        self.fixed = wm_config.updates_per_step
        self.ms = 0.0  # learner milliseconds not yet spent
        self.iterations = 0.0  # fixed rate: fractions carried over
        self._updates, self._features = self._update_count(), learner.features_computed
        self._steps = 0  # steps of the chunk under way, charged at the next chunk
        # the tau the costs scale with: M-less encodes one frame per sequence and per stored correction
        # whatever tau is, so it pays the calibrated costs
        self._tau = wm_config.sequence_length if learner.network.recurrent else None
        if self.fixed is None:
            learner.may_replay = self.split.may_replay

    def _update_count(self) -> int:
        """The rule's updates so far: its policy's, and a teacher model's (BD-COACH), each at the table's
        cost of one policy update (the teacher model is the smaller network; its batch the larger)."""
        return self.learner.updates + getattr(self.learner, "teacher_updates", 0)

    def policy_ms(self, steps: int) -> float:
        """The policy's cost since the last call, ``steps`` step records handled."""
        count = self._update_count()
        updates, features = count - self._updates, self.learner.features_computed - self._features
        self._updates, self._features = count, self.learner.features_computed
        return self.costs.policy_ms(updates, features, steps, self._tau)

    def chunk(self, steps: int, now: float, *, ready: bool = True, resting: bool = False) -> int:
        """World-model iterations for the next ``steps`` steps; ``ready``: the world model has the
        frames to train (its steps count towards the split's world-model floor); ``resting``: learning
        rests (``Learner.resting``), so none, and the idle time is not banked."""
        policy = self.policy_ms(self._steps)
        self._steps = steps
        if resting:
            self.split.charge(POLICY, policy / 1000.0, now)
            self.ms = min(self.ms + steps * self.costs.ms_per_step - policy, 0.0)
            return 0
        if self.fixed is not None:
            self.iterations += steps * self.fixed
            whole = int(self.iterations)
            self.iterations -= whole
            return whole
        earned = steps * self.costs.ms_per_step
        self.split.charge(POLICY, policy / 1000.0, now)
        self.ms += earned - policy
        if self.enabled and self.wm_config.schedule == "continuous":
            wm_ms = self.costs.wm_ms(
                self.wm_config.loss_steps,
                self._tau,
                recall=getattr(self.learner.network, "recall_steps", 0) > 0,
                batch=self.wm_config.batch_sequences,
                targets=self.wm_config.targets,
            )
            whole = max(0, int(self.ms // wm_ms))
            self.ms -= whole * wm_ms
            if ready:
                self.split.count(now, steps=steps, iterations=whole)
        else:
            whole, self.ms = 0, min(self.ms, 0.0)  # nothing to spend it on: idle time is not banked
        self.split.charge(WORLD_MODEL, max(0.0, earned - policy) / 1000.0, now)
        return whole


class FinishedStep(NamedTuple):
    """What ``SeedRun.finish_step`` did with a step.

    correction: the answer as the rule read it (masked to the stage's taught dims). executed: the
    action the env got. reward. gave: whether the answer corrects. episode_end: the finished
    episode's row (step, return, feedback_steps) or None. terminal: its last observation and how it
    ended, or None. evaluated: the new evaluation point, or None.
    """

    correction: Correction
    executed: np.ndarray
    reward: float
    gave: bool
    episode_end: dict | None
    terminal: dict | None
    evaluated: dict | None


class SeedRun:
    """One seed's training run, a step at a time, for any teacher.

    ``begin_step()`` hands the world model its budget and gives the agent's action for this
    step; the caller asks its teacher (``SimulatedTeacher.correct(run.env, action, run.step - 1)``
    here, a websocket client under ``studio serve --clock lockstep``) and passes the answer to
    ``finish_step()``, which executes, learns, ends episodes and evaluates on schedule. The same
    answers give the same run, bit for bit, whoever computes them.

    Attributes the caller reads: ``env`` (its true state is the teacher's), ``step`` (steps
    begun, from 1), ``episode`` (from 1; a new one begins after ``finish_step`` reports the
    end), ``obs``, ``curve`` (the evaluations so far), ``episodes`` (finished training episodes).
    """

    def __init__(self, config: SimulateConfig, seed: int, world_model_init: WorldModelInit | None = None) -> None:
        torch.set_num_threads(1)
        keep_freed_memory()
        torch.manual_seed(seed)
        self.config, self.seed = config, seed
        self.started = time.perf_counter()
        self.env = make_env(config.env, episode_steps=config.episode_steps)
        # stages (studio.envs.stages): stage k runs until step stage_ends[k], in its env and with its heads
        self.curriculum: Curriculum | None = None
        self.stage, self.stage_ends = 0, [config.steps]
        if config.curriculum is not None:
            self.curriculum = curriculum_for(self.env, config.curriculum.stages)
            self.stage_ends = [start + k for start, (_, k) in zip(config.curriculum.start_steps(), config.curriculum.stages)]
            self.env.close()
            self.env = self._stage_env()
        self.eval_env = self._stage_env()
        self.network = Network(config.model, self.env.action_dim, *stage_heads(self.curriculum, config.curriculum))
        if world_model_init is not None:  # the world model from a file; the policy from this seed, as a cold start's
            world_model_init.apply(self.network, env=config.env)
        wm_config = config.world_model
        self.world_model = BackgroundWorldModel(network=self.network, config=wm_config, rng=np.random.default_rng([seed, 1]))
        self.learner = make_learner(
            config.method,
            network=self.network,
            dcoach=config.dcoach,
            imitation=config.imitation,
            history=wm_config.sequence_length,
            rng=np.random.default_rng([seed, 2]),
            feature_refresh=wm_config.feature_refresh,
            rest_after=wm_config.rest_after,
        )
        self.driver = Driver.of(config.method, self.learner)  # who drives (studio.runtime.step)
        self.learner.undo_copies = False  # no undo here: a served session's learner keeps them
        self.budget = LearnerBudget(config.costs, wm_config, self.learner, enabled=self.world_model.trainer.enabled)
        # with an actor lag the agent acts on weights ``actor_lag`` steps old, as serve's actor acts on
        # the learner's last published snapshot
        self.acting = self.network if config.actor_lag == 0 else copy.deepcopy(self.network)
        self._snapshots: deque = deque()
        self.actor = make_actor(self.acting, config)
        self.history = History(wm_config.sequence_length, self.env.action_dim)
        self.continuous = wm_config.schedule == "continuous"
        self.curve = [{**self._evaluate(0), "mistakes": 0, "feedback_steps": 0}]
        self.episodes: list[dict] = []
        self.mistakes = 0  # answers the teacher said were mistakes (Correction.erred), in all
        self._mistakes_at_evaluation = 0
        self.step, self.episode = 0, 0
        self.episode_return, self.episode_feedback = 0.0, 0
        self.agent_action: np.ndarray | None = None
        self.obs = self._start_episode(seed)

    # -- stages --------------------------------------------------------------------------
    @property
    def taught(self) -> np.ndarray | None:
        """(A,) bool: the dims the current stage teaches (None without stages: all of them)."""
        return None if self.curriculum is None else self.curriculum.taught(self.stage)

    @property
    def stage_start(self) -> int:
        """The step the current stage began after (0: the first stage, or no stages)."""
        return 0 if self.stage == 0 else self.stage_ends[self.stage - 1]

    @property
    def stage_name(self) -> str | None:
        return None if self.curriculum is None else self.curriculum.stages[self.stage].name

    def _adjust(self, action: np.ndarray) -> np.ndarray:
        """The policy's action as the current stage executes it (held dims held)."""
        return action if self.curriculum is None else self.curriculum.apply(action, self.stage)

    def _stage_env(self) -> ImageObservation:
        options = None if self.curriculum is None else self.curriculum.stages[self.stage].env_options
        return make_env(self.config.env, episode_steps=self.config.episode_steps, options=options)

    def _evaluate(self, step: int) -> dict:
        point = evaluation_point(self.network, self.eval_env, self.config, step, adjust=self._adjust if self.curriculum else None)
        return point if self.curriculum is None else {**point, "stage": self.stage_name}

    def _enter_stage(self, stage: int) -> int:
        """Stage ``stage`` begins (between two episodes): its heads, its world model, its env.
        Returns the seed its first episode resets with (a re-made env starts a fresh stream)."""
        before = self.curriculum.stages[self.stage].env_options
        self.stage = stage
        self.learner.enter_stage(stage, keep=self.config.curriculum.keep)
        if self.config.curriculum.world_model == "reset":
            self.world_model.reinitialise(int(np.random.SeedSequence([self.seed, 4, stage]).generate_state(1)[0]))
            if self.config.actor_lag:
                self._snapshots.clear()
                self.acting.load_state_dict(self.network.state_dict())
        if self.curriculum.stages[stage].env_options != before:
            self.env.close()
            self.eval_env.close()
            self.env, self.eval_env = self._stage_env(), self._stage_env()
        return int(np.random.SeedSequence([self.seed, 5, stage]).generate_state(1)[0])

    def _start_episode(self, reset_seed: int | None) -> np.ndarray:
        obs, info = self.env.reset(seed=reset_seed)
        self.state = info["state"]
        self.episode += 1
        self.actor.reset()
        self.history.reset(obs)
        self.world_model.buffer.start_episode(obs)
        return obs

    @property
    def done(self) -> bool:
        return self.step >= self.config.steps

    def begin_step(self) -> np.ndarray:
        """Step ``step + 1`` begins: the agent's action for it."""
        self.step += 1
        if (self.step - 1) % CHUNK == 0:
            self._sync_world_model()
            iterations = self.budget.chunk(
                CHUNK, now=(self.step - 1) / CONTROL_HZ, ready=self.world_model.trainer.ready(), resting=self.learner.resting
            )
            if self.continuous:
                self.world_model.submit(iterations, margin=2 * CHUNK)  # a chunk may also start an episode
        if self.config.actor_lag:
            while self._snapshots and self._snapshots[0][0] < self.step - self.config.actor_lag:
                self.acting.load_state_dict(self._snapshots.popleft()[1], assign=True)
        self.agent_action = self._adjust(self.actor.act(self.obs))
        return self.agent_action

    def finish_step(self, correction: Correction) -> FinishedStep:
        """Apply the teacher's answer to the step begun (``studio.runtime.step.decide``, as real time
        does); returns what happened."""
        step, agent_action = self.step, self.agent_action
        decided = decide(
            step=step,
            agent_action=agent_action,
            correction=correction,
            history=self.history,
            driver=self.driver,
            taught=self.taught if self.curriculum is not None else None,
        )
        correction, executed, gave = decided.correction, decided.executed, decided.corrects
        self.learner.update(decided.policy_step)
        if self.config.actor_lag:
            self._snapshots.append((step, {k: v.detach().clone() for k, v in self.network.state_dict().items()}))
        self.episode_feedback += int(gave)
        self.mistakes += int(gave and correction.erred)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        self.actor.commit(executed)
        self.history.push(executed, obs)
        self.world_model.buffer.add(executed, obs)
        self.episode_return += reward
        self.obs, self.state = obs, info["state"]
        episode_end = evaluated = None
        terminal = None
        # a stage's last step ends the episode under way: the next stage begins with a new one
        switching = step == self.stage_ends[self.stage] and self.stage + 1 < len(self.stage_ends)
        if terminated or truncated or switching:
            terminal = {"obs": obs, "terminated": bool(terminated), "truncated": bool(truncated or not terminated)}
            episode_end = {"step": step, "return": self.episode_return, "feedback_steps": self.episode_feedback}
            self.episodes.append(episode_end)
            self.learner.end_episode()
            if not self.continuous:
                self.world_model.submit(self.config.world_model.episode_end_iterations, margin=0)
                self._sync_world_model()
            self.episode_return, self.episode_feedback = 0.0, 0
            reset_seed = None
            if switching:  # the stage's end figures, in its own settings, before the next one begins
                evaluated = self._evaluated(step)
                reset_seed = self._enter_stage(self.stage + 1)
            self.obs = self._start_episode(reset_seed)
        if evaluated is None and (step % self.config.eval_every == 0 or step == self.config.steps):
            evaluated = self._evaluated(step)
        return FinishedStep(correction, executed, float(reward), gave, episode_end, terminal, evaluated)

    def _evaluated(self, step: int) -> dict:
        """An evaluation point of the curve, with the teacher's figures since the last one."""
        evaluated = {
            **self._evaluate(step),
            "mistakes": self.mistakes - self._mistakes_at_evaluation,  # since the last evaluation
            "feedback_steps": self.learner.feedback_steps,
        }  # since the start
        self._mistakes_at_evaluation = self.mistakes
        self.curve.append(evaluated)
        return evaluated

    def _sync_world_model(self) -> None:
        """Take the trained world-model weights; the policy's cached features age by their iterations."""
        self.world_model.sync()
        self.learner.world_model_version = self.world_model.trainer.iterations

    def close(self) -> dict:
        """Stop the world-model thread; the run's result (as ``run_seed`` returns it)."""
        # the weights of the last evaluation, before the world model's last chunk is taken in
        final = {k: v.detach().clone() for k, v in self.network.state_dict().items()}
        self._sync_world_model()
        self.world_model.close()
        preview = preview_predictions(self.network, self.eval_env, self.config, adjust=self._adjust if self.curriculum else None)
        self.env.close()
        self.eval_env.close()
        return {
            "seed": self.seed,
            "curve": self.curve,
            "episodes": self.episodes,
            "feedback_steps": self.learner.feedback_steps,
            "mistakes": self.mistakes,
            "policy_updates": self.learner.updates,
            "replays_dropped": self.learner.replays_dropped,
            "rested_steps": self.learner.rested_steps,
            "features_computed": self.learner.features_computed,
            "wm_updates": self.world_model.trainer.iterations,
            "wm_last_loss": self.world_model.trainer.last_loss,
            "wall_seconds": time.perf_counter() - self.started,
            "preview": preview,
            "network": {
                "state_dict": final,
                "action_dim": self.env.action_dim,
                **({"heads": self.curriculum.heads} if self.curriculum else {}),
            },
        }
