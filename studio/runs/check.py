"""`studio check`: will this task teach? A minute of the env before an hour of teaching.

    random episodes (uniform actions in [-1, 1]) on env seeds 0, 1, ...  -> returns, lengths, frames
    the oracle's episodes on the same seeds, where there is an oracle      -> returns, lengths, frames
    optionally, simulate's world-model trainer on the random episodes for a few seconds, then its
        next-frame error on held-out random episodes beside copying the frame (``pretrain.held_out_quality``)
    -> ``Report``: the figures and the warnings a user can act on (``Report.lines``)

Frames are the agent's 64x64 grayscale frames in [0, 1], compared step to step within an episode.
What a warning says and when it fires is in ``Report.warnings``; the thresholds are below, set so that
the built-in tasks, which teach, pass (docs/guides/tasks.md has their figures).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np

from studio.core.config import FRAME_MARK, task_of
from studio.envs import ImageObservation

CROP_MARGIN = 0.05  # the suggested crop keeps this share of the frame around what moved
CROP_WORTH = 0.5  # a crop is suggested where it keeps at most this share of the picture
CHANGED = 8 / 255  # a pixel changed between two frames by more than this (8 gray levels) counts as moving
# The built-in tasks and examples/dot_on_rail.py, which teach (random and oracle episodes, the table in
# docs/guides/tasks.md): a pixel changes by 0.0004-0.006 a step on average (car racing's random car, which
# hardly moves, 0.00015), 10-94 % of the pixels ever change, and 32-82 pixels change a step (the policy
# that moves most); in the lunar lander's whole picture squeezed to 64x64 (lunarlander-full), whose lander
# is 5x6 pixels, 21.
STILL_FRAME = 1e-4  # mean |change| of a pixel a step below this (in both policies' episodes): the frame hardly changes
STILL_PIXELS = 0.005  # or fewer of the pixels than this ever change
SMALL_MOTION = 24  # fewer pixels of 64x64 than this change a step (the policy that moves most): what moves is small
LONG_EPISODE = 1200  # steps (a minute at 20 Hz): long for a person to teach
SLOW_STEP_MS = 25.0  # half of a 20 Hz step: the env leaves the agent too little of the control loop's time
KEYED_DIMS = 3  # action dimensions that get keys (runtime/keys.py)
HELD_OUT_EPISODES = 2  # the world model's held-out random episodes (simulate's evaluation seeds)
DIM_NAMES = {"carracing": (("steer", "gas", "brake"),)}  # whose keys act on several dims at once (runtime/keys.py)


class FrameChange:
    """How much the agent's frames change from one step to the next, accumulated over episodes."""

    def __init__(self) -> None:
        self.steps = 0
        self._mean_change = 0.0  # summed over steps: the mean |o_{t+1} - o_t| of a step's pixels
        self._moving = 0  # summed over steps: pixels that changed by more than CHANGED
        self._low: np.ndarray | None = None  # per pixel, the lowest and highest value seen
        self._high: np.ndarray | None = None
        self._last: np.ndarray | None = None

    def start(self, frame: np.ndarray) -> None:
        """An episode's first frame (nothing is compared across episodes)."""
        self._last = frame
        self._extend(frame)

    def add(self, frame: np.ndarray) -> None:
        change = np.abs(frame - self._last)
        self._mean_change += float(change.mean())
        self._moving += int(np.count_nonzero(change > CHANGED))
        self.steps += 1
        self._last = frame
        self._extend(frame)

    def _extend(self, frame: np.ndarray) -> None:
        if self._low is None:
            self._low, self._high = frame.copy(), frame.copy()
        else:
            np.minimum(self._low, frame, out=self._low)
            np.maximum(self._high, frame, out=self._high)

    def figures(self) -> dict:
        """``mean_change`` (mean |change| a pixel a step), ``moving_pixels`` (pixels of 64x64 changed by
        more than CHANGED, a step on average), ``ever_changed`` (the share of pixels that changed at all)."""
        if not self.steps:
            return {"mean_change": None, "moving_pixels": None, "ever_changed": None}
        return {
            "mean_change": self._mean_change / self.steps,
            "moving_pixels": self._moving / self.steps,
            "ever_changed": float(np.mean(self._high - self._low > CHANGED)),
            "moving_box": self.moving_box(),
        }

    def moving_box(self) -> tuple[float, float, float, float] | None:
        """Where the pixels that ever changed lie, as a crop window (left, top, right, bottom in
        fractions of the frame) with a margin of CROP_MARGIN of the frame around them; None if none did."""
        if self._low is None:
            return None
        rows, cols = np.nonzero(self._high - self._low > CHANGED)
        if not len(rows):
            return None
        height, width = self._low.shape
        left, right = cols.min() / width - CROP_MARGIN, (cols.max() + 1) / width + CROP_MARGIN
        top, bottom = rows.min() / height - CROP_MARGIN, (rows.max() + 1) / height + CROP_MARGIN
        return (round(max(0.0, left), 2), round(max(0.0, top), 2), round(min(1.0, right), 2), round(min(1.0, bottom), 2))


@dataclasses.dataclass
class Rollouts:
    """One policy's episodes: what they returned, how long they ran, how they ended, their frames."""

    policy: str
    returns: list[float] = dataclasses.field(default_factory=list)
    lengths: list[int] = dataclasses.field(default_factory=list)
    terminated: int = 0  # episodes the env ended
    truncated: int = 0  # episodes the time limit ended
    unfinished: int = 0  # steps of the episode the time budget stopped (0: none was stopped)
    step_seconds: float = 0.0  # in env.step (the physics, the picture, the frame)
    frames: FrameChange = dataclasses.field(default_factory=FrameChange)
    kept: list[tuple[np.ndarray, np.ndarray]] = dataclasses.field(default_factory=list, repr=False)
    """(frames uint8 (T+1, 64, 64), actions (T, A)) per episode, when asked to keep them."""

    @property
    def steps(self) -> int:
        return self.frames.steps

    def figures(self) -> dict:
        returns = np.asarray(self.returns, dtype=np.float64)
        return {
            "episodes": len(self.returns),
            "steps": self.steps,
            "terminated": self.terminated,
            "truncated": self.truncated,
            "unfinished_steps": self.unfinished,
            "length_mean": float(np.mean(self.lengths)) if self.lengths else None,
            "length_min": min(self.lengths, default=None),
            "length_max": max(self.lengths, default=None),
            "return_mean": float(returns.mean()) if returns.size else None,
            "return_std": float(returns.std(ddof=1)) if returns.size > 1 else 0.0 if returns.size else None,
            "step_ms": 1000 * self.step_seconds / self.steps if self.steps else None,
            **self.frames.figures(),
        }


def roll_out(
    env: ImageObservation, choose: Callable[[np.ndarray], np.ndarray], *, policy: str, episodes: int, deadline: float, keep: bool = False
) -> Rollouts:
    """Up to ``episodes`` episodes of ``choose(obs) -> action in [-1, 1]`` on env seeds 0, 1, ..., until
    ``time.perf_counter()`` passes ``deadline`` (an episode under way then is stopped: ``unfinished``)."""
    from studio.envs import to_uint8

    result = Rollouts(policy)
    for seed in range(episodes):
        if seed and time.perf_counter() >= deadline:
            break
        obs, _ = env.reset(seed=seed)
        result.frames.start(obs)
        frames, actions = [to_uint8(obs)], []
        total, steps = 0.0, 0
        while True:
            action = np.asarray(choose(obs), dtype=np.float32)
            start = time.perf_counter()
            obs, reward, terminated, truncated, _ = env.step(action)
            result.step_seconds += time.perf_counter() - start
            result.frames.add(obs)
            if keep:
                frames.append(to_uint8(obs))
                actions.append(action)
            total += reward
            steps += 1
            if terminated or truncated:
                result.returns.append(total)
                result.lengths.append(steps)
                result.terminated += bool(terminated)
                result.truncated += not terminated
                break
            if time.perf_counter() >= deadline:
                result.unfinished = steps
                break
        if keep:
            result.kept.append((np.stack(frames), np.stack(actions)))
        if result.unfinished:
            break
    return result


def fit_world_model(env_name: str, env: ImageObservation, random: Rollouts, seconds: float) -> dict:
    """Simulate's world-model trainer (the task's network and settings) on the random episodes' frames
    for ``seconds``, then its next-frame error on HELD_OUT_EPISODES held-out random episodes beside
    copying the frame (``pretrain.held_out_quality``: simulate's evaluation seeds, uniform actions)."""
    import torch

    from studio.core.config import PretrainConfig, task_defaults
    from studio.core.threads import learner_torch_threads
    from studio.learners import WorldModelTrainer
    from studio.model import Network
    from studio.runs.pretrain import held_out_quality

    defaults = task_defaults(env_name)
    torch.set_num_threads(learner_torch_threads())  # what a served session's learner gets here
    torch.manual_seed(0)
    network = Network(defaults.model, env.action_dim)
    trainer = WorldModelTrainer(network=network, config=defaults.world_model, rng=np.random.default_rng(0))
    for frames, actions in random.kept:
        trainer.buffer.start_episode(frames[0] / 255.0)
        for action, frame in zip(actions, frames[1:]):
            trainer.buffer.add(action, frame / 255.0)
    result = {"seconds": seconds, "frames": len(trainer.buffer), "iterations": 0, "sequence_steps": defaults.world_model.sampled_length + 1}
    if not trainer.ready():
        return {
            **result,
            "skipped": f"{len(trainer.buffer)} random frames, under the {defaults.world_model.min_transitions} the trainer waits for",
        }
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        if trainer.train(1) is None:
            return {**result, "skipped": f"no random episode lasts the {result['sequence_steps']} steps of a training sequence"}
    result.update(iterations=trainer.iterations, seconds=time.perf_counter() - start, train_loss=trainer.last_loss)
    quality = PretrainConfig(
        env=env_name,
        noise="uniform",
        noise_scale=1.0,
        eval_episodes=HELD_OUT_EPISODES,
        episode_steps=None,
        steps=defaults.world_model.min_transitions + 1,
        model=defaults.model,
        world_model=dataclasses.replace(defaults.world_model, updates_per_step=1.0),
    )
    return {**result, **held_out_quality(network, env, quality)}


@dataclasses.dataclass
class Report:
    """What `studio check` found."""

    env: str
    action_low: list[float]
    action_high: list[float]
    dims: list[str]  # each action dimension's name
    keys: list[str]  # the keys a person teaches with, and what each does
    episode_limit: int | None
    random: Rollouts
    oracle: Rollouts | None
    oracle_name: str | None
    world_model: dict | None
    seconds: float

    def _crop_hint(self, figures: list[dict]) -> str:
        """The frame option that keeps what moved, where it would cut a good part of the picture away."""
        boxes = [f["moving_box"] for f in figures if f.get("moving_box") is not None]
        if not boxes or FRAME_MARK in self.env:
            return " in render(): draw what moves larger, or draw less around it"
        left, top = min(b[0] for b in boxes), min(b[1] for b in boxes)
        right, bottom = max(b[2] for b in boxes), max(b[3] for b in boxes)
        if (right - left) * (bottom - top) > CROP_WORTH:
            return " in render(): draw what moves larger, or draw less around it"
        return (
            f" (everything that moved lies in {left:g}-{right:g} of the width and {top:g}-{bottom:g} of the height: "
            f"--env '{self.env}{FRAME_MARK}crop={left:g},{top:g},{right:g},{bottom:g}' keeps only that), or draw it larger in render()"
        )

    def warnings(self) -> list[str]:
        """What a user can act on, most important first."""
        found = []
        rollouts = [r for r in (self.random, self.oracle) if r is not None]
        figures = [r.figures() for r in rollouts]
        if not any(r.returns for r in rollouts):
            seen = max(r.steps for r in rollouts)
            found.append(
                f"episodes never end within {seen} steps: set --episode-steps N (a person teaches episodes of "
                "a minute or less: 1200 steps at 20 Hz)"
            )
        lengths = [f["length_mean"] for f in figures if f["length_mean"] is not None]
        if lengths and max(lengths) > LONG_EPISODE:
            found.append(
                f"episodes last {max(lengths):.0f} steps ({max(lengths) / 20:.0f} s at 20 Hz), long for a person "
                "to teach: set --episode-steps N"
            )
        change = max(f["mean_change"] or 0.0 for f in figures)
        ever = max(f["ever_changed"] or 0.0 for f in figures)
        moving = max(f["moving_pixels"] or 0.0 for f in figures)
        if change < STILL_FRAME or ever < STILL_PIXELS:
            found.append(
                f"the frame hardly changes: a step changes a pixel by {change:.5f} on average and {ever:.2%} of "
                "the pixels ever change, so the agent cannot see what its actions do: draw what moves larger "
                "and with contrast, and check that render() draws the state after the step"
            )
        elif moving < SMALL_MOTION:
            found.append(
                f"what moves covers under {SMALL_MOTION} pixels of 64x64: crop or zoom the frame"
                + (
                    " (--env lunarlander: a window that follows the lander; lunarlander-pad: fixed around the pad)"
                    if task_of(self.env).startswith("lunarlander")
                    else self._crop_hint(figures)
                )
                + f"; at most {moving:.1f} pixels change a step"
            )
        if self.oracle is not None:
            verdict = oracle_gap(self.random, self.oracle)
            if verdict is not None:
                found.append(verdict)
        step_ms = max(f["step_ms"] or 0.0 for f in figures)
        if step_ms > SLOW_STEP_MS:
            found.append(
                f"a step takes {step_ms:.0f} ms (the physics, the picture and the frame): studio serve's 20 Hz loop "
                "has 50 ms a step for the env and the agent together: draw a smaller picture or lower --hz"
            )
        if len(self.dims) > KEYED_DIMS:
            found.append(
                f"only the first {KEYED_DIMS} of the {len(self.dims)} action dimensions get keys: a person cannot "
                "correct the others (split the action into stages, docs/guides/custom-env.md)"
            )
        if self.world_model is not None and self.world_model.get("skipped"):
            found.append(f"the world model could not train: {self.world_model['skipped']}")
        return found

    def to_dict(self) -> dict:
        return {
            "env": self.env,
            "action_low": self.action_low,
            "action_high": self.action_high,
            "dims": self.dims,
            "keys": self.keys,
            "episode_limit": self.episode_limit,
            "oracle_name": self.oracle_name,
            "seconds": self.seconds,
            "random": self.random.figures(),
            "oracle": None if self.oracle is None else self.oracle.figures(),
            "world_model": self.world_model,
            "warnings": self.warnings(),
        }

    def lines(self) -> list[str]:
        """The report as a person reads it."""
        out = [
            f"{self.env}: {len(self.dims)} action dimension(s), episodes of at most {self.episode_limit or '?'} steps, "
            f"{self.seconds:.0f} s of episodes"
        ]
        out.append("actions (the agent's -1 and +1 are the env's low and high)")
        for i, name in enumerate(self.dims):
            out.append(f"  dim {i}  {name:<14} env units [{self.action_low[i]:g}, {self.action_high[i]:g}]")
        out.append(f"  keys    {', '.join(self.keys)}")
        columns = [self.random] + ([self.oracle] if self.oracle is not None else [])
        heads = ["random"] + ([f"oracle ({self.oracle_name})"] if self.oracle is not None else [])
        figures = [r.figures() for r in columns]

        def row(label: str, cells: list[str]) -> str:
            return f"  {label:<22}" + "".join(f"{c:<30}" for c in cells).rstrip()

        out.append(row("episodes", heads))
        out.append(
            row(
                "episodes, steps",
                [
                    f"{f['episodes']}, {f['steps']}" + (f" (+{f['unfinished_steps']} unfinished)" if f["unfinished_steps"] else "")
                    for f in figures
                ],
            )
        )
        out.append(
            row(
                "length (min-max)",
                ["-" if f["length_mean"] is None else f"{f['length_mean']:.0f} ({f['length_min']}-{f['length_max']})" for f in figures],
            )
        )
        out.append(row("ended by env / limit", [f"{f['terminated']} / {f['truncated']}" for f in figures]))
        out.append(
            row("return", ["-" if f["return_mean"] is None else f"{f['return_mean']:+.1f} +- {f['return_std']:.1f}" for f in figures])
        )
        out.append(row("frame change a step", [_maybe(f["mean_change"], "{:.5f}") for f in figures]))
        out.append(row("pixels moving a step", [_maybe(f["moving_pixels"], "{:.1f} of 4096") for f in figures]))
        out.append(row("pixels ever changed", [_maybe(f["ever_changed"], "{:.1%}", scale=1.0) for f in figures]))
        out.append(row("a step (env + frame)", [_maybe(f["step_ms"], "{:.1f} ms") for f in figures]))
        wm = self.world_model
        if wm is not None:
            if wm.get("skipped"):
                out.append(f"world model: not trained ({wm['skipped']})")
            else:
                better = wm["wm_eval_loss"] < wm["copy_eval_loss"]
                out.append(
                    f"world model: {wm['iterations']} iterations in {wm['seconds']:.0f} s on {wm['frames']} random frames; "
                    f"held-out next-frame MSE {wm['wm_eval_loss']:.5f}, copying the frame {wm['copy_eval_loss']:.5f} "
                    f"({wm['wm_eval_loss'] / max(wm['copy_eval_loss'], 1e-12):.2f} x), the mean frame {wm['mean_eval_loss']:.5f}: "
                    + (
                        "it already beats copying the frame"
                        if better
                        else "not yet better than copying the frame (a short fit often is not; a run trains it all along)"
                    )
                )
        found = self.warnings()
        out.append(
            "warnings:"
            if found
            else "no warnings: the frame shows motion, episodes end" + (", the oracle beats random" if self.oracle is not None else "")
        )
        out += [f"  - {w}" for w in found]
        if self.oracle is None:
            out.append("no oracle: pass --oracle module:function to compare one with random (studio simulate needs one)")
        return out


def _maybe(value: float | None, form: str, scale: float = 1.0) -> str:
    return "-" if value is None else form.format(value * scale)


def oracle_gap(random: Rollouts, oracle: Rollouts) -> str | None:
    """The warning where the oracle's mean return is no better than random's, beyond twice the noise of
    the two means (their standard errors); None where it is better."""
    if not random.returns or not oracle.returns:
        return None
    r, o = np.asarray(random.returns), np.asarray(oracle.returns)
    noise = math.sqrt(sum(x.var(ddof=1) / x.size if x.size > 1 else 0.0 for x in (r, o)))
    if o.mean() - r.mean() > 2 * noise:
        return None
    return (
        f"the oracle is no better than random: check it ({o.mean():+.1f} against {r.mean():+.1f} over {o.size} and "
        f"{r.size} episodes); a simulated teacher teaches what it does, and studio's curves measure the agent between "
        "random (0) and the oracle (1)"
    )


def check(
    env_name: str,
    *,
    oracle_name: str | None = None,
    episodes: int = 20,
    seconds: float = 60.0,
    world_model_seconds: float = 30.0,
    episode_steps: int | None = None,
) -> Report:
    """Run the check (see the module's docstring).

    Raises:
        StudioError: a bad env id, or an oracle that cannot be loaded or fails.
    """
    from studio.core.errors import StudioError
    from studio.envs import make_env
    from studio.runtime.keys import ACTION_NAMES, controls
    from studio.teachers import ORACLES, check_oracle, load_oracle

    env = make_env(env_name, episode_steps=episode_steps)
    try:
        oracle = None
        if oracle_name is not None or env_name in ORACLES:
            oracle = load_oracle(oracle_name, env_name)
            check_oracle(oracle, env, oracle_name or env_name)
        start = time.perf_counter()
        rng = np.random.default_rng(0)
        share = seconds / 2 if oracle is not None else seconds
        random = roll_out(
            env,
            lambda _: rng.uniform(-1, 1, env.action_dim),
            policy="random",
            episodes=episodes,
            deadline=start + share,
            keep=world_model_seconds > 0,
        )
        oracle_rollouts = None
        if oracle is not None:

            def act(_obs: np.ndarray) -> np.ndarray:
                try:
                    return env.normalize_action(oracle(env.env))
                except Exception as exc:  # user code: any error in it is bad input, not a crash
                    raise StudioError(f"oracle {oracle_name or env_name!r} failed during an episode: {type(exc).__name__}: {exc}") from None

            oracle_rollouts = roll_out(env, act, policy="oracle", episodes=episodes, deadline=start + seconds)
        spent = time.perf_counter() - start
        world_model = fit_world_model(env_name, env, random, world_model_seconds) if world_model_seconds > 0 else None
        names = ACTION_NAMES.get(task_of(env_name), DIM_NAMES.get(task_of(env_name), ([f"action {i}" for i in range(env.action_dim)],)))[0]
        return Report(
            env=env_name,
            action_low=[float(v) for v in np.ravel(env.env.action_space.low)],
            action_high=[float(v) for v in np.ravel(env.env.action_space.high)],
            dims=list(names),
            keys=[c.key_label for c in controls(env_name, env.action_dim)],
            episode_limit=env.spec.max_episode_steps,
            random=random,
            oracle=oracle_rollouts,
            oracle_name=None if oracle is None else (oracle_name or env_name),
            world_model=world_model,
            seconds=spent,
        )
    finally:
        env.close()
