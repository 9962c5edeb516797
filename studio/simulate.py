"""`studio simulate`: a simulated teacher trains the agent from pixels, headless, for N seeds.

One seed, one process, one torch thread per Python thread, no sleeping:

    main thread        obs --Actor--> a_t --SimulatedTeacher--> h_t or a_teacher --learner update
                        +-- env.step(executed action) -> o_{t+1} -> SequenceBuffer
                        (the executed action is the teacher's while HG-DAgger's teacher intervenes,
                        and DAgger's with probability beta; else the agent's)
                        every eval_every steps: the policy alone on fixed evaluation seeds
    world-model thread  trains a private copy of the world model, CHUNK steps' budget at a time,
                        on the records that existed when the chunk began; at each chunk boundary
                        the main thread waits for it and takes its weights

The two threads meet only at chunk boundaries, so a run is deterministic, and the world model's
weights reach the actor half a second late at most, as in `studio serve` where the learner thread
publishes snapshots.

Outputs (``write_outputs``)::

    OUT/summary.json   aggregate curve and run figures (fields named in the README)
    OUT/curves.csv     one row per (seed, evaluation point)
    OUT/curves.png     mean with a min-max band across seeds, oracle and random lines
    OUT/predictions.png  the first seed's world model at the end: real next frames above, its
                       predictions below, along an evaluation episode
"""

from __future__ import annotations

import concurrent.futures
import copy
import csv
import json
import multiprocessing
import queue
import sys
from collections import deque
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from studio.buffers import History
from studio.config import SimulateConfig, WorldModelConfig
from studio.envs import ImageObservation, make_env
from studio.envs.stages import Curriculum, curriculum_for, mask_feedback
from studio.learners import PolicyStep, WorldModelTrainer, make_learner
from studio.learners.world_model import PredictionQuality
from studio.learners.world_model_io import WorldModelInit
from studio.learners.schedule import POLICY, WORLD_MODEL, TimeSplit
from studio.model import Actor, Network
from studio.threads import keep_freed_memory
from studio.teachers import Correction, SimulatedTeacher, load_oracle

EVAL_SEED_BASE = 1_000_000  # evaluation episodes use env seeds EVAL_SEED_BASE + k, for every run
CONTROL_HZ = 20.0
PROGRESS_EVERY = 50
CHUNK = 10  # steps between world-model weight hand-overs (0.5 s at 20 Hz)
NETWORK_FORMAT = "studio-network-1"  # OUT/networks/seed-N.pt

Progress = Callable[[int], None]


def _episode_return(env: ImageObservation, seed: int, choose: Callable[[np.ndarray], np.ndarray], after=None) -> float:
    obs, _ = env.reset(seed=seed)
    total, done = 0.0, False
    while not done:
        action = choose(obs)
        obs, reward, terminated, truncated, _ = env.step(action)
        if after is not None:
            after(action)
        total += reward
        done = terminated or truncated
    return total


def make_actor(network: Network, config: SimulateConfig) -> Actor:
    return Actor(network, memory=config.model.actor_memory, window=config.world_model.sequence_length)


def evaluate_policy(network: Network, env: ImageObservation, episodes: int, config: SimulateConfig,
                    scene: Callable[[np.ndarray], None] | None = None,
                    quality: PredictionQuality | None = None, finals: list[dict] | None = None,
                    adjust: Callable[[np.ndarray], np.ndarray] | None = None) -> list[float]:
    """Returns of the policy acting alone (fresh LSTM state each episode) on the fixed seeds.
    ``scene``, if given, receives the full-colour scene after each reset and after each step;
    ``quality`` collects the world model's predictions of these held-out frames (the returns are
    the same with or without it); ``finals``, if given, gets each episode's last info; ``adjust``
    turns the policy's action into the executed one (a stage's held dims, ``Curriculum.apply``)."""
    actor = make_actor(network, config)
    returns = []
    for k in range(episodes):
        actor.reset()
        obs, _ = env.reset(seed=EVAL_SEED_BASE + k)
        if scene is not None:
            scene(env.last_frame)
        total, done = 0.0, False
        while not done:
            action = actor.act(obs)
            if adjust is not None:
                action = adjust(action)
            previous = obs
            obs, reward, terminated, truncated, info = env.step(action)
            predicted = actor.commit(action, predict=quality is not None)
            if quality is not None:
                quality.add(previous, predicted, obs)
            if scene is not None:
                scene(env.last_frame)
            total += reward
            done = terminated or truncated
        returns.append(total)
        if finals is not None:
            finals.append(info)
    return returns


def success_rates(env: ImageObservation, finals: list[dict]) -> dict:
    """The rates the env declares in ``metadata["success_rates"]`` (name -> (numerator, denominator),
    two info counters that add up within an episode; conveyor: orange selection, pear rejection),
    pooled over the episodes' last infos. None where nothing was counted; {} for other envs."""
    rates = {}
    for name, (numerator, denominator) in env.metadata.get("success_rates", {}).items():
        total = sum(info.get(denominator, 0) for info in finals)
        rates[name] = float(sum(info.get(numerator, 0) for info in finals) / total) if total else None
    return rates


def _evaluation(network: Network, env: ImageObservation, config: SimulateConfig, step: int,
                adjust: Callable[[np.ndarray], np.ndarray] | None = None) -> dict:
    """One point of the curve: the returns, the prediction quality and the env's success rates
    (``success_rates``, only where the env declares some) on the evaluation episodes."""
    quality = PredictionQuality(reconstructs=config.model.arch == "mless")
    finals: list[dict] = []
    returns = evaluate_policy(network, env, config.eval_episodes, config, quality=quality, finals=finals, adjust=adjust)
    rates = success_rates(env, finals)
    return {"step": step, "returns": returns, **quality.losses(), **({"success_rates": rates} if rates else {})}


def preview_predictions(network: Network, env: ImageObservation, config: SimulateConfig, frames: int = 8,
                        every: int = 6, adjust: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
    """Real next frames and the world model's predictions of them along an evaluation episode.

    Returns:
        (2, frames, 64, 64) uint8: row 0 what happened, row 1 what the model expected.
    """
    actor = make_actor(network, config)
    obs, _ = env.reset(seed=EVAL_SEED_BASE)
    real, predicted = [obs], [obs]  # the first column: the start frame, twice
    for t in range(frames * every):
        action = actor.act(obs)
        if adjust is not None:
            action = adjust(action)
        guess = actor.commit(action, predict=True)
        obs, _, terminated, truncated, _ = env.step(action)
        if t % every == every - 1:
            real.append(obs)
            predicted.append(guess)
        if terminated or truncated:
            break
    return (np.clip(np.stack([real, predicted]), 0, 1) * 255).astype(np.uint8)


def reference_returns(config: SimulateConfig) -> dict:
    """Oracle and uniform-random returns on the evaluation seeds (the normalisation's 1 and 0)."""
    env = make_env(config.env, episode_steps=config.episode_steps)
    oracle = load_oracle(config.oracle, config.env)
    oracle_returns, random_returns = [], []
    for k in range(config.eval_episodes):
        oracle_returns.append(_episode_return(env, EVAL_SEED_BASE + k, lambda _: env.normalize_action(oracle(env.env))))
        rng = np.random.default_rng(k)
        random_returns.append(
            _episode_return(env, EVAL_SEED_BASE + k, lambda _: rng.uniform(-1, 1, env.action_dim).astype(np.float32))
        )
    env.close()
    return {"oracle_return": float(np.mean(oracle_returns)), "random_return": float(np.mean(random_returns))}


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
        self.split = TimeSplit(wm_config.policy_share)
        self.fixed = wm_config.updates_per_step
        self.ms = 0.0  # learner milliseconds not yet spent
        self.iterations = 0.0  # fixed rate: fractions carried over
        self._updates, self._features = learner.updates, learner.features_computed
        self._steps = 0  # steps of the chunk under way, charged at the next chunk
        if self.fixed is None:
            learner.may_replay = self.split.may_replay

    def policy_ms(self, steps: int) -> float:
        """The policy's cost since the last call, ``steps`` step records handled."""
        updates, features = self.learner.updates - self._updates, self.learner.features_computed - self._features
        self._updates, self._features = self.learner.updates, self.learner.features_computed
        return steps * self.costs.step_ms + updates * self.costs.policy_update_ms + features * self.costs.feature_ms

    def chunk(self, steps: int, now: float) -> int:
        """World-model iterations for the next ``steps`` steps."""
        policy = self.policy_ms(self._steps)
        self._steps = steps
        if self.fixed is not None:
            self.iterations += steps * self.fixed
            whole = int(self.iterations)
            self.iterations -= whole
            return whole
        earned = steps * self.costs.ms_per_step
        self.split.charge(POLICY, policy / 1000.0, now)
        self.ms += earned - policy
        if self.enabled and self.wm_config.schedule == "continuous":
            wm_ms = self.costs.wm_ms(self.wm_config.loss_steps)
            whole = max(0, int(self.ms // wm_ms))
            self.ms -= whole * wm_ms
        else:
            whole, self.ms = 0, min(self.ms, 0.0)  # nothing to spend it on: idle time is not banked
        self.split.charge(WORLD_MODEL, max(0.0, earned - policy) / 1000.0, now)
        return whole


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
        self.network = Network(config.model, self.env.action_dim, self.curriculum.heads if self.curriculum else None)
        if world_model_init is not None:  # the world model from a file; the policy from this seed, as a cold start's
            world_model_init.apply(self.network, env=config.env)
        wm_config = config.world_model
        self.world_model = BackgroundWorldModel(network=self.network, config=wm_config, rng=np.random.default_rng([seed, 1]))
        self.learner = make_learner(config.method, network=self.network, dcoach=config.dcoach, imitation=config.imitation,
                                    history=wm_config.sequence_length, rng=np.random.default_rng([seed, 2]),
                                    feature_refresh=wm_config.feature_refresh)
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
    def stage_name(self) -> str | None:
        return None if self.curriculum is None else self.curriculum.stages[self.stage].name

    def _adjust(self, action: np.ndarray) -> np.ndarray:
        """The policy's action as the current stage executes it (held dims held)."""
        return action if self.curriculum is None else self.curriculum.apply(action, self.stage)

    def _stage_env(self) -> ImageObservation:
        options = None if self.curriculum is None else self.curriculum.stages[self.stage].env_options
        return make_env(self.config.env, episode_steps=self.config.episode_steps, options=options)

    def _evaluate(self, step: int) -> dict:
        point = _evaluation(self.network, self.eval_env, self.config, step, adjust=self._adjust if self.curriculum else None)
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
        wm_config = self.config.world_model
        if (self.step - 1) % CHUNK == 0:
            self._sync_world_model()
            iterations = self.budget.chunk(CHUNK, now=(self.step - 1) / CONTROL_HZ)
            if self.continuous:
                self.world_model.submit(iterations, margin=2 * CHUNK)  # a chunk may also start an episode
        if self.config.actor_lag:
            while self._snapshots and self._snapshots[0][0] < self.step - self.config.actor_lag:
                self.acting.load_state_dict(self._snapshots.popleft()[1], assign=True)
        self.agent_action = self._adjust(self.actor.act(self.obs))
        return self.agent_action

    def finish_step(self, correction: Correction) -> dict:
        """Apply the teacher's answer to the step begun; returns what happened (``executed``,
        ``reward``, ``gave``, ``episode_end``: the finished episode's row or None, ``terminal``: its
        last observation and how it ended, ``evaluated``: the new evaluation point or None)."""
        step, agent_action = self.step, self.agent_action
        if self.curriculum is not None:  # the keys of dims this stage does not teach do nothing
            h, action = mask_feedback(correction.h, correction.action, self.taught, agent_action)
            correction = correction._replace(h=h, action=action)
        executed = self.learner.executed_action(agent_action, correction.action, step - 1)
        frames, actions, valid = self.history.snapshot()
        self.learner.update(PolicyStep(frames, actions, valid, agent_action, correction.h, step, correction.action))
        if self.config.actor_lag:
            self._snapshots.append((step, {k: v.detach().clone() for k, v in self.network.state_dict().items()}))
        gave = correction.action is not None or bool(np.any(correction.h != 0))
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
        return {"executed": executed, "reward": float(reward), "gave": gave, "episode_end": episode_end,
                "terminal": terminal, "evaluated": evaluated}

    def _evaluated(self, step: int) -> dict:
        """An evaluation point of the curve, with the teacher's figures since the last one."""
        evaluated = {**self._evaluate(step),
                     "mistakes": self.mistakes - self._mistakes_at_evaluation,  # since the last evaluation
                     "feedback_steps": self.learner.feedback_steps}  # since the start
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
            "features_computed": self.learner.features_computed,
            "wm_updates": self.world_model.trainer.iterations,
            "wm_last_loss": self.world_model.trainer.last_loss,
            "wall_seconds": time.perf_counter() - self.started,
            "preview": preview,
            "network": {"state_dict": final, "action_dim": self.env.action_dim,
                        **({"heads": self.curriculum.heads} if self.curriculum else {})},
        }


def run_seed(config: SimulateConfig, seed: int, progress: Progress | None = None,
             world_model_init: WorldModelInit | None = None) -> dict:
    """Train one seed with the simulated teacher; returns its evaluation curve and counters.
    ``world_model_init``: the world model it starts from (None: from nothing, as the paper)."""
    run = SeedRun(config, seed, world_model_init)
    teacher = SimulatedTeacher(oracle=load_oracle(config.oracle, config.env), config=config.teacher,
                               rng=np.random.default_rng([seed, 3]), method=config.method)
    while not run.done:
        agent_action = run.begin_step()
        outcome = run.finish_step(teacher.correct(run.env, agent_action, run.step - 1, run.taught))
        if outcome["episode_end"] is not None:
            teacher.reset()
        if progress is not None and run.step % PROGRESS_EVERY == 0:
            progress(PROGRESS_EVERY)
    if progress is not None and config.steps % PROGRESS_EVERY:
        progress(config.steps % PROGRESS_EVERY)
    return run.close()


# -- running many seeds ----------------------------------------------------------------------

_progress_queue = None


def _init_worker(queue) -> None:
    global _progress_queue
    _progress_queue = queue
    torch.set_num_threads(1)


def _run_seed_in_worker(config: SimulateConfig, seed: int, world_model_init: WorldModelInit | None) -> dict:
    return run_seed(config, seed, progress=_progress_queue.put, world_model_init=world_model_init)


def _references_in_worker(config: SimulateConfig) -> dict:
    torch.set_num_threads(1)
    return reference_returns(config)


def run(config: SimulateConfig, *, show_progress: bool = True,
        world_model_init: WorldModelInit | None = None) -> tuple[dict, list[dict]]:
    """Run every seed (in ``config.workers`` processes) and the reference policies; every seed's
    world model starts from ``world_model_init`` where one is given."""
    from tqdm import tqdm

    started = time.perf_counter()
    total = config.steps * len(config.seeds)
    bar = tqdm(total=total, unit="step", desc=f"simulate {config.env} {config.method}/{config.model.arch}",
               disable=not show_progress, file=sys.stderr, smoothing=0.05)
    if config.workers == 1:
        references = reference_returns(config)
        results = [run_seed(config, seed, progress=bar.update, world_model_init=world_model_init) for seed in config.seeds]
    else:
        context = multiprocessing.get_context("spawn")
        queue = context.Manager().Queue()
        with concurrent.futures.ProcessPoolExecutor(
            max_workers=config.workers, mp_context=context, initializer=_init_worker, initargs=(queue,)
        ) as pool:
            ref_future = pool.submit(_references_in_worker, config)
            futures = [pool.submit(_run_seed_in_worker, config, seed, world_model_init) for seed in config.seeds]
            pending = set(futures) | {ref_future}
            while pending:
                done, pending = concurrent.futures.wait(pending, timeout=0.2)
                while not queue.empty():
                    bar.update(queue.get())
                for future in done:
                    future.result()  # raise a worker's error here, not later
            while not queue.empty():
                bar.update(queue.get())
            references = ref_future.result()
            results = [f.result() for f in futures]
    bar.close()
    summary = summarize(config, references, results, time.perf_counter() - started,
                        world_model_init=world_model_init.record() if world_model_init is not None else None)
    return summary, results


def normalize(value: float, references: dict) -> float:
    """(R - R_random) / (R_oracle - R_random): 0 is the random policy, 1 the teacher."""
    oracle, random = references["oracle_return"], references["random_return"]
    return (value - random) / (oracle - random if abs(oracle - random) > 1e-9 else 1.0)


QUALITY_FIELDS = ("wm_eval_loss", "copy_eval_loss", "mean_eval_loss")


def _mean_of(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def summarize(config: SimulateConfig, references: dict, results: list[dict], wall_seconds: float,
              world_model_init: dict | None = None) -> dict:
    """summary.json's fields. ``world_model_init``: the record (``WorldModelInit.record``) of the world
    model the seeds started from, None for a cold start."""
    oracle, random = references["oracle_return"], references["random_return"]
    rate_names = list(results[0]["curve"][0].get("success_rates", {}))  # the env's, in its order

    curve = []
    for i, point in enumerate(results[0]["curve"]):
        per_seed = np.array([float(np.mean(r["curve"][i]["returns"])) for r in results])
        curve.append({
            "step": point["step"],
            "return_mean": float(per_seed.mean()),
            "return_min": float(per_seed.min()),
            "return_max": float(per_seed.max()),
            "normalized_mean": float(normalize(per_seed.mean(), references)),
            "normalized_min": float(normalize(per_seed.min(), references)),
            "normalized_max": float(normalize(per_seed.max(), references)),
            "mistakes_mean": float(np.mean([r["curve"][i].get("mistakes", 0) for r in results])),
            "feedback_steps_mean": _mean_of(r["curve"][i].get("feedback_steps") for r in results),
            **{name: _mean_of(r["curve"][i].get(name) for r in results) for name in QUALITY_FIELDS},
            **{name: _mean_of(r["curve"][i]["success_rates"][name] for r in results) for name in rate_names},
            **({"stage": point["stage"]} if "stage" in point else {}),
        })
    total_steps = config.steps * len(results)
    seed_seconds = sum(r["wall_seconds"] for r in results)
    return {
        "env": config.env,
        "method": config.method,
        "arch": config.model.arch,
        "seeds": list(config.seeds),
        "steps": config.steps,
        "oracle_return": oracle,
        "random_return": random,
        "curve": curve,
        "final_normalized_mean": curve[-1]["normalized_mean"],
        "final_return_mean": curve[-1]["return_mean"],
        "feedback_steps_mean": float(np.mean([r["feedback_steps"] for r in results])),
        "mistakes_mean": float(np.mean([r.get("mistakes", 0) for r in results])),
        **{name: curve[-1][name] for name in QUALITY_FIELDS},
        "success_rates": rate_names,  # each a field here (the last evaluation's) and in every curve point
        **{name: curve[-1][name] for name in rate_names},
        "wm_updates_per_step": float(sum(r["wm_updates"] for r in results) / total_steps),
        "wall_seconds": wall_seconds,
        "steps_per_second": float(total_steps / seed_seconds),
        "eval_episodes": config.eval_episodes,
        "eval_every": config.eval_every,
        "workers": config.workers,
        "config": config.to_dict(),
        "world_model_init": world_model_init,
        **({"stages": stage_summaries(config, curve, rate_names)} if config.curriculum is not None else {}),
        "torch": torch.__version__,
    }


def stage_summaries(config: SimulateConfig, curve: list[dict], rate_names: list[str]) -> list[dict]:
    """summary.json's ``stages``: each stage's name, steps, the step it starts after, and its end
    figures (the seeds' mean return, normalised return and success rates at its last step,
    evaluated with its own settings)."""
    by_step = {point["step"]: point for point in curve}
    keep = ("step", "return_mean", "return_min", "return_max", "normalized_mean", *rate_names)
    stages = []
    for start, (name, steps) in zip(config.curriculum.start_steps(), config.curriculum.stages):
        end = by_step.get(start + steps)
        stages.append({"name": name, "steps": steps, "start_step": start,
                       "end": None if end is None else {k: end.get(k) for k in keep}})
    return stages


def write_outputs(out: Path, summary: dict, results: list[dict]) -> None:
    """summary.json, curves.csv (one row per seed and evaluation point) and curves.png."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    with open(out / "curves.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["seed", "step", "minutes_at_20hz", "return", "normalized", "eval_returns"])
        for r in results:
            for point in r["curve"]:
                value = float(np.mean(point["returns"]))
                writer.writerow([r["seed"], point["step"], round(point["step"] / CONTROL_HZ / 60, 4), round(value, 4),
                                 round(normalize(value, summary), 4), " ".join(f"{x:.3f}" for x in point["returns"])])
    plot_curves(out / "curves.png", [summary])
    write_preview(out / "predictions.png", results[0]["preview"])
    for r in results:
        if r.get("network") is not None:
            save_network(out / "networks" / f"seed-{r['seed']}.pt", r["network"], summary, r)


def save_network(path: Path, state: dict, summary: dict, result: dict) -> None:
    """One seed's final network, as its last evaluation used it, with what `studio eval` needs to
    rebuild and evaluate it (plain tensors and numbers: it loads with ``weights_only=True``)."""
    config = summary["config"]
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": NETWORK_FORMAT, "state_dict": state["state_dict"], "action_dim": int(state["action_dim"]),
                "model": config["model"], "env": config["env"], "episode_steps": config["episode_steps"],
                "oracle": config["oracle"], "method": config["method"], "seed": int(result["seed"]),
                "steps": int(config["steps"]), "eval_episodes": int(config["eval_episodes"]),
                "sequence_length": int(config["world_model"]["sequence_length"]),
                "last_returns": [float(x) for x in result["curve"][-1]["returns"]],
                # with stages: the heads' dims and the stages (the last one's settings are how it acts)
                **({"heads": [list(dims) for dims in state["heads"]], "stages": [list(stage) for stage in config["curriculum"]["stages"]]}
                   if "heads" in state else {})}, path)


def write_preview(path: Path, preview: np.ndarray, scale: int = 3) -> None:
    """Two rows of frames (real, predicted), upscaled, with a gap between them."""
    import cv2

    rows, count, size = preview.shape[:3]
    canvas = np.full((rows * (size + 4), count * (size + 4)), 255, dtype=np.uint8)
    for r in range(rows):
        for c in range(count):
            canvas[r * (size + 4) : r * (size + 4) + size, c * (size + 4) : c * (size + 4) + size] = preview[r, c]
    cv2.imwrite(str(path), cv2.resize(canvas, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST))


def plot_curves(path: Path, summaries: list[dict], title: str | None = None, names: list[str] | None = None) -> None:
    """Mean return with a min-max band across seeds, per run; oracle and random as lines. Where the
    first run's env has success rates (``success_rates``), a second panel shows their means.

    ``names``: a legend name per run (default: method / arch), for runs that share both.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rate_names = summaries[0].get("success_rates") or []
    if rate_names:
        fig, (ax, rates_ax) = plt.subplots(2, 1, figsize=(7, 6.6), dpi=120, sharex=True, height_ratios=(3, 2))
        _plot_rates(rates_ax, summaries, rate_names, names)
    else:
        fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    for k, summary in enumerate(summaries):
        steps = [p["step"] for p in summary["curve"]]
        name = names[k] if names else f"{summary['method']} / {summary['arch']}"
        label = f"{name} ({len(summary['seeds'])} seeds)"
        ax.plot(steps, [p["return_mean"] for p in summary["curve"]], lw=2, label=label)
        ax.fill_between(steps, [p["return_min"] for p in summary["curve"]], [p["return_max"] for p in summary["curve"]], alpha=0.25)
    first = summaries[0]
    ax.axhline(first["oracle_return"], color="tab:green", ls="--", lw=1.2, label="oracle teacher")
    ax.axhline(first["random_return"], color="tab:gray", ls=":", lw=1.2, label="random policy")
    if not rate_names:
        ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return")
    ax.set_title(title or f"{first['env']}: learning from pixels with a simulated teacher")
    minutes = ax.secondary_xaxis("top", functions=(lambda s: s / CONTROL_HZ / 60, lambda m: m * CONTROL_HZ * 60))
    minutes.set_xlabel("minutes of teaching at 20 Hz")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _plot_rates(ax, summaries: list[dict], rate_names: list[str], names: list[str] | None) -> None:
    """Each run's mean success rates against steps, one line style per rate."""
    styles = ("-", "--", ":", "-.")
    for k, summary in enumerate(summaries):
        name = names[k] if names else f"{summary['method']} / {summary['arch']}"
        steps = [p["step"] for p in summary["curve"]]
        for rate, style in zip(rate_names, styles * len(rate_names)):
            values = [np.nan if p.get(rate) is None else p[rate] for p in summary["curve"]]
            ax.plot(steps, values, ls=style, lw=1.6, color=f"C{k}", label=f"{name}: {rate.replace('_', ' ')}")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation rate")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=7)
