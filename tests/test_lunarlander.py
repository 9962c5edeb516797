"""The lunar lander from pixels (studio.envs.lunarlander): the frame after the step, the keys on the
right engines, gymnasium's heuristic as the oracle, its frames and its mirror."""

import gymnasium as gym
import numpy as np
import pytest
from helpers import assert_the_checker_passes_and_the_spec_rebuilds, assert_the_mirror_gives_the_oracles_action

from studio.envs import make_env, to_observation
from studio.envs.lunarlander import PAD_COLUMNS, VIEW_ROWS, WINDOW, follow_window, lander_column
from studio.learners import corrected_action
from studio.runtime.keys import controls
from studio.study.report import episode_success
from studio.teachers import ORACLES

SCALE = 30.0  # gymnasium's pixels per world unit


@pytest.mark.parametrize(
    "task, crop",
    [
        ("lunarlander-full", lambda f: f),
        ("lunarlander", follow_window),
        ("lunarlander-pad", lambda f: f[:VIEW_ROWS, PAD_COLUMNS[0] : PAD_COLUMNS[1]]),
    ],
)
def test_the_frame_is_gymnasiums_own_picture_after_the_step(task, crop):
    """Stepped beside the stock LunarLanderContinuous-v3 (same seed, the same actions in its (main, side)
    order, rendered as often: the exhaust's particles fade at each render), every frame is the stock
    env's render after that step, and the state is its observation after it."""
    env = make_env(task)
    stock = gym.make("LunarLanderContinuous-v3", render_mode="rgb_array")
    obs, info = env.reset(seed=3)
    stock_state, _ = stock.reset(seed=3)
    np.testing.assert_array_equal(env.last_frame, stock.render())
    np.testing.assert_allclose(info["state"], stock_state)
    rng = np.random.default_rng(0)
    previous = obs
    for _ in range(25):
        action = rng.uniform(-1, 1, 2).astype(np.float32)  # (side, main), the agent's normalised units
        obs, reward, terminated, _, info = env.step(action)
        stock_state, stock_reward, stock_terminated, _, _ = stock.step(action[::-1])
        picture = stock.render()
        np.testing.assert_array_equal(env.last_frame, picture)
        np.testing.assert_allclose(obs, to_observation(crop(picture)), atol=1e-6)
        np.testing.assert_allclose(info["state"], stock_state)
        assert reward == pytest.approx(stock_reward) and terminated == stock_terminated
        assert not np.array_equal(obs, previous)  # the lander moves every step: a new frame, not the last one again
        previous = obs
        if terminated:
            break
    assert obs.shape == (64, 64) and obs.dtype == np.float32


def episode_after(action: np.ndarray, steps: int = 8) -> tuple[float, float]:
    """The lander's vertical and angular velocity after ``steps`` steps of one normalised action from seed 0."""
    env = make_env("lunarlander", episode_steps=50)
    env.reset(seed=0)
    for _ in range(steps):
        env.step(action)
    lander = env.unwrapped.lander
    return float(lander.linearVelocity[1]), float(lander.angularVelocity)


def test_the_arrow_keys_drive_the_engines_a_person_expects():
    """Left / right: the side engines, dim 0 (tilt left, tilt right); down / up: the main engine, dim 1.
    A D-COACH correction with the up key moves the main engine's action up, within [-1, 1]; the up key's
    teleoperation fires the main engine, the left key's tilts the lander left (counter-clockwise)."""
    keys = {c.key: c for c in controls("lunarlander", 2)}
    assert set(keys) == {"ArrowLeft", "ArrowRight", "ArrowDown", "ArrowUp"}
    assert [keys[k].plain_label for k in ("ArrowLeft", "ArrowRight", "ArrowDown", "ArrowUp")] == [
        "tilt left",
        "tilt right",
        "less thrust",
        "more thrust",
    ]
    up, down, left = keys["ArrowUp"], keys["ArrowDown"], keys["ArrowLeft"]
    np.testing.assert_array_equal(up.h, [0, 1])
    np.testing.assert_array_equal(left.h, [-1, 0])
    for agent in (np.array([0.3, -0.2], np.float32), np.array([0.9, 0.95], np.float32)):
        label = corrected_action(agent, up.h, 1.0)
        assert label[0] == agent[0] and label[1] > agent[1] and -1 <= label[1] <= 1
        assert corrected_action(agent, down.h, 1.0)[1] < agent[1]
    env = make_env("lunarlander")
    np.testing.assert_allclose(env.scale_action(up.action), [0.0, 1.0])  # the env's (side, main): full thrust
    thrust, _ = episode_after(up.action)
    coast, spin = episode_after(down.action)  # no engine at all: the spin the start's random push gave
    assert thrust > coast + 2  # the main engine slows the fall
    _, spin_left = episode_after(left.action)
    _, spin_right = episode_after(keys["ArrowRight"].action)
    assert spin_left > spin + 0.5 and spin_right < spin - 0.5  # Box2D's angles run counter-clockwise: left is positive


def test_the_oracle_is_gymnasiums_heuristic_and_beats_random():
    env = make_env("lunarlander")
    oracle = ORACLES["lunarlander"]
    from gymnasium.envs.box2d.lunar_lander import heuristic

    returns = {"oracle": [], "random": []}
    rng = np.random.default_rng(0)
    for seed in (0, 1):
        for policy in returns:
            obs, info = env.reset(seed=seed)
            total, done, steps = 0.0, False, 0
            while not done:
                if policy == "oracle":
                    action = oracle(env.env)
                    main, side = heuristic(env.unwrapped, info["state"])
                    np.testing.assert_allclose(action, [side, main], rtol=1e-6)
                    normalised = env.normalize_action(action)
                else:
                    normalised = rng.uniform(-1, 1, 2).astype(np.float32)
                obs, reward, terminated, truncated, info = env.step(normalised)
                total, steps, done = total + reward, steps + 1, terminated or truncated
            returns[policy].append(total)
            if policy == "oracle":
                assert terminated and steps < 300  # it lands, in about 190 steps
    assert min(returns["oracle"]) > 200 > 0 > max(returns["random"])


def test_follow_keeps_the_lander_in_the_middle_of_its_window():
    env = make_env("lunarlander")
    env.reset(seed=2)
    oracle = ORACLES["lunarlander"]
    for _ in range(60):
        env.step(env.normalize_action(oracle(env.env)))
        picture = env.last_frame
        x = env.unwrapped.lander.position[0] * SCALE
        column = lander_column(picture)
        assert column is not None and abs(column - x) < 6
        left = int(np.clip(round(column - WINDOW / 2), 0, picture.shape[1] - WINDOW))
        np.testing.assert_array_equal(follow_window(picture), picture[:VIEW_ROWS, left : left + WINDOW])
    assert lander_column(np.zeros((400, 600, 3), np.uint8)) is None  # out of sight: the window stays in the middle


def test_the_mirror_gives_a_remote_teacher_the_oracles_action():
    assert_the_mirror_gives_the_oracles_action("lunarlander", 30)


def test_gymnasiums_checker_passes_and_the_spec_rebuilds_the_env():
    assert_the_checker_passes_and_the_spec_rebuilds("lunarlander")


def test_each_frame_is_a_task_with_the_keys_the_oracle_and_the_settings():
    """The frame option is the task's name: each one is known wherever a task is (config.py spells the
    names out, since it must not import the envs)."""
    from studio.core.config import task_defaults
    from studio.envs import EPISODE_STEPS, TASKS
    from studio.envs.lunarlander import FRAMES
    from studio.runtime.keys import ACTION_NAMES
    from studio.study.report import LUNARLANDER_TASKS

    assert set(FRAMES.values()) == {"follow", "pad", "full"}
    for task in FRAMES:
        assert task in TASKS and task in ACTION_NAMES and ORACLES[task] is ORACLES["lunarlander"]
        assert task_defaults(task) == task_defaults("lunarlander") and EPISODE_STEPS[task] == 400
    assert task_defaults("lunarlander").dcoach.buffer_capacity == 2000
    assert LUNARLANDER_TASKS == tuple(FRAMES)


def test_a_study_counts_a_landing_on_the_pad_as_a_success():
    """Both legs on the ground between the flags at the episode's end; the oracle's landings are successes."""
    env = make_env("lunarlander-pad")
    oracle = ORACLES["lunarlander"]
    _, info = env.reset(seed=0)
    states, done = [info["state"]], False
    while not done:
        _, _, terminated, truncated, info = env.step(env.normalize_action(oracle(env.env)))
        states.append(info["state"])
        done = terminated or truncated
    states = np.stack(states)
    assert episode_success("lunarlander-pad", states, 20.0)
    assert not episode_success("lunarlander", states[:50], 20.0)  # still in the air
    off_pad = states.copy()
    off_pad[-1, 0] = 0.5
    assert not episode_success("lunarlander", off_pad, 20.0)
