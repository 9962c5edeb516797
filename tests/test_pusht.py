"""Push-T from pixels (studio.envs.pusht): the frame after the step, the keys on the directions a
person expects, the physics' facts, the exact coverage, the scripted pusher beating random, its
mirror, and `studio check` on it."""

import json
import math

import numpy as np
import pytest
from helpers import assert_the_checker_passes_and_the_spec_rebuilds, assert_the_mirror_gives_the_oracles_action, run_cli

from studio.envs import make_env, to_observation
from studio.envs.pusht import (
    AGENT_RADIUS,
    ARENA,
    FRAMES,
    GOAL_POSE,
    SUCCESS_COVERAGE,
    TABLE_MARGIN,
    coverage,
    pusher,
    table_window,
)
from studio.learners import corrected_action
from studio.runtime.keys import controls
from studio.teachers import ORACLES


def agent_row_column(picture: np.ndarray) -> tuple[float, float]:
    """Where the agent is drawn in a picture (the centre of its navy pixels), as (row, column)."""
    rows, columns = np.nonzero(np.all(picture == (20, 35, 120), axis=-1))
    return float(rows.mean()), float(columns.mean())


@pytest.mark.parametrize("task, crop", [("pusht", table_window), ("pusht-full", lambda f: f)])
def test_the_frame_is_the_picture_after_the_step(task, crop):
    """Every frame is the env's own picture of the state after that step, cropped as the task says;
    the agent's moves show in it, and the picture shows the agent where the state says it is."""
    env = make_env(task)
    obs, info = env.reset(seed=3)
    np.testing.assert_array_equal(info["state"], env.unwrapped.state)
    previous = obs
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        picture = env.last_frame
        assert picture.shape == (ARENA, ARENA, 3)
        np.testing.assert_allclose(obs, to_observation(crop(picture)), atol=1e-6)
        row, column = agent_row_column(picture)
        assert abs(column - info["state"][0]) < 1.0 and abs(row - info["state"][1]) < 1.0
        assert not np.array_equal(obs, previous)  # the agent moves: a new frame, not the last one again
        assert 0.0 <= reward <= 1.0 and not terminated and not truncated
        previous = obs
    assert obs.shape == (64, 64) and obs.dtype == np.float32
    assert table_window(picture).shape == (ARENA - 2 * TABLE_MARGIN, ARENA - 2 * TABLE_MARGIN, 3)


def state_after(action, steps: int = 6, agent=(256.0, 400.0)) -> np.ndarray:
    """The state after ``steps`` steps of one normalised action, from the agent at ``agent`` (at
    rest) and the block at the middle, upright, out of its way."""
    env = make_env("pusht", episode_steps=50)
    env.reset(seed=0)
    env.unwrapped.set_state([*agent, 256.0, 100.0, 0.0])
    for _ in range(steps):
        _, _, _, _, info = env.step(np.asarray(action, np.float32))
    return info["state"]


def test_the_arrow_keys_move_the_agent_the_way_they_point():
    """Left / right: dim 0, the agent's x; down / up: dim 1, up on the screen (pymunk's y, the
    picture's row, falls). A D-COACH correction with the right key moves dim 0 up; HG-DAgger's right
    key drives the agent right at full speed."""
    keys = {c.key: c for c in controls("pusht", 2)}
    assert [keys[k].plain_label for k in ("ArrowLeft", "ArrowRight", "ArrowDown", "ArrowUp")] == [
        "move left",
        "move right",
        "move down",
        "move up",
    ]
    np.testing.assert_array_equal(keys["ArrowRight"].h, [1, 0])
    np.testing.assert_array_equal(keys["ArrowUp"].h, [0, 1])
    agent = np.array([0.2, -0.4], np.float32)
    assert corrected_action(agent, keys["ArrowRight"].h, 1.0)[0] > agent[0]
    moves = {key: state_after(keys[key].action)[:2] - (256.0, 400.0) for key in keys}
    assert moves["ArrowRight"][0] > 40 and abs(moves["ArrowRight"][1]) < 1e-6
    assert moves["ArrowLeft"][0] < -40 and abs(moves["ArrowLeft"][1]) < 1e-6
    assert moves["ArrowUp"][1] < -40 and abs(moves["ArrowUp"][0]) < 1e-6  # up the screen: y falls
    assert moves["ArrowDown"][1] > 40 and abs(moves["ArrowDown"][0]) < 1e-6
    # held, the agent settles at 12 px a step (REACH 30 px, the stock PD controller)
    speed = state_after([1.0, 0.0], steps=12, agent=(60.0, 400.0))[0] - state_after([1.0, 0.0], steps=11, agent=(60.0, 400.0))[0]
    assert speed == pytest.approx(12.2, abs=0.1)
    np.testing.assert_array_equal(state_after([0.0, 0.0])[:2], (256.0, 400.0))  # no action: the agent stays put
    # the agent stays on the table, inside the walls, however long a key is held
    assert state_after([1.0, 1.0], steps=40)[:2].max() < 506.0 - AGENT_RADIUS
    assert state_after([-1.0, 1.0], steps=40)[:2].min() > 5.0 + AGENT_RADIUS


def test_the_block_moves_only_while_pushed():
    """The stock table: no friction, and pymunk's damping 0 takes a body's speed away after each
    physics step, so a pushed block stops when the agent stops."""
    env = make_env("pusht")
    env.reset(seed=0)
    env.unwrapped.set_state([240.0, 320.0, 300.0, 250.0, 0.0])  # the agent left of the stem (x 285-315, y 280-370)
    for _ in range(6):
        _, _, _, _, info = env.step(np.array([1.0, 0.0], np.float32))
    assert info["state"][2] > 305.0  # pushed right
    _, _, _, _, info = env.step(np.array([-1.0, 0.0], np.float32))  # the agent backs off (still pushing at first: the lag)
    left = info["state"][2:]
    for _ in range(3):
        _, _, _, _, info = env.step(np.array([-1.0, 0.0], np.float32))
    np.testing.assert_array_equal(info["state"][2:], left)  # not a hair's breadth more


def test_coverage_is_the_exact_overlap_with_the_target():
    assert coverage(GOAL_POSE) == pytest.approx(1.0)
    upright = (256.0, 256.0, 0.0)
    # shifted 10 px along the bar: the bar keeps 110 of 120 px, the stem 20 of 30
    assert coverage((266.0, 256.0, 0.0), goal=upright) == pytest.approx((110 * 30 + 20 * 90) / 6300)
    assert coverage((256.0, 266.0, 0.0), goal=upright) == pytest.approx((20 * 120 + 10 * 30 + 80 * 30) / 6300)
    # upside down with its bar over the stem's end: each part of one meets each part of the other but the bars
    assert coverage((256.0, 376.0, math.pi), goal=upright) == pytest.approx((900 + 1800 + 900) / 6300)
    assert coverage((60.0, 60.0, 0.0)) == 0.0
    env = make_env("pusht")
    env.reset(seed=0)
    env.unwrapped.set_state([60.0, 60.0, *GOAL_POSE])
    _, reward, _, _, info = env.step(np.zeros(2, np.float32))
    assert info["coverage"] == pytest.approx(1.0) and info["is_success"] and reward == 1.0


def run_episode(env, policy, seed: int, steps: int, rng=None) -> tuple[float, float]:
    _, info = env.reset(seed=seed)
    total, best = 0.0, 0.0
    for _ in range(steps):
        if policy == "oracle":
            action = env.normalize_action(ORACLES["pusht"](env.env))
            np.testing.assert_array_equal(action, pusher(info["state"]))  # the oracle reads the true state
        else:
            action = rng.uniform(-1, 1, 2).astype(np.float32)
        _, reward, _, _, info = env.step(action)
        total, best = total + reward, max(best, info["coverage"])
    return total, best


def test_the_scripted_pusher_solves_push_t_and_beats_random():
    """Three fixed seeds, 200 steps each (the task's episodes are 300): the pusher gets the block over
    95 % of the target in each; random actions hardly touch it."""
    env = make_env("pusht", episode_steps=200)
    rng = np.random.default_rng(0)
    for seed in (0, 1, 2):
        oracle_return, oracle_best = run_episode(env, "oracle", seed, 200)
        random_return, random_best = run_episode(env, "random", seed, 200, rng)
        assert oracle_best > SUCCESS_COVERAGE and random_best < 0.5
        assert oracle_return > random_return + 40


def test_the_pusher_stops_on_the_target_and_goes_round_the_block():
    """On the target it does nothing. Started right of the stem of an upright block whose target lies
    up and to the right, it must push from the left: it gets round the stem's end without touching
    the block, pushes from the left, and brings the block onto the target."""
    np.testing.assert_array_equal(pusher([100.0, 100.0, *GOAL_POSE]), [0.0, 0.0])
    env = make_env("pusht")
    env.reset(seed=0)
    env.unwrapped.set_state([200.0, 420.0, 150.0, 330.0, 0.0])  # the stem spans x 135-165, y 360-450
    first_push, best = None, 0.0
    for _ in range(250):
        before = env.unwrapped.state
        _, _, _, _, info = env.step(env.normalize_action(ORACLES["pusht"](env.env)))
        if first_push is None and not np.array_equal(info["state"][2:], before[2:]):
            first_push = before[:2]
        best = max(best, info["coverage"])
        if best > SUCCESS_COVERAGE:
            break
    assert first_push is not None and first_push[0] < 135.0 - AGENT_RADIUS + 5.0  # from the stem's left
    assert best > SUCCESS_COVERAGE


def test_the_mirror_gives_a_remote_teacher_the_oracles_action():
    assert_the_mirror_gives_the_oracles_action("pusht", 40)


def test_gymnasiums_checker_passes_and_the_spec_rebuilds_the_env():
    assert_the_checker_passes_and_the_spec_rebuilds("pusht")


def test_each_frame_is_a_task_with_the_keys_the_oracle_and_the_episodes():
    from studio.core.config import task_defaults
    from studio.envs import EPISODE_STEPS, TASKS
    from studio.runtime.keys import ACTION_NAMES

    assert set(FRAMES.values()) == {"table", "full"}
    for task in FRAMES:
        assert task in TASKS and task in ACTION_NAMES and ORACLES[task] is ORACLES["pusht"]
        assert EPISODE_STEPS[task] == 300 and make_env(task).spec.max_episode_steps == 300
        assert task_defaults(task) == task_defaults("pusht")
    assert AGENT_RADIUS == 15.0


def test_studio_check_runs_on_push_t(tmp_path):
    """A tiny `studio check`: two short episodes of each policy, no world-model fit."""
    out = tmp_path / "check.json"
    done = run_cli(
        "check",
        "--env",
        "pusht",
        "--episodes",
        "2",
        "--seconds",
        "10",
        "--episode-steps",
        "120",
        "--world-model-seconds",
        "0",
        "--json",
        out,
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(out.read_text())
    assert "move right" in done.stdout and "move up" in done.stdout
    assert report["random"]["episodes"] == report["oracle"]["episodes"] == 2
    assert report["oracle"]["return_mean"] > report["random"]["return_mean"]
    assert report["random"]["length_mean"] == 120
