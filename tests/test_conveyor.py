"""The simulated orange selector: the belt's geometry, the success rules, what the agent sees, the
oracle, and its success rates in `studio simulate` and `studio eval`."""

import json
import math
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

from studio.envs import conveyor as belt
from studio.envs import make_env
from studio.runtime.evaluation import success_rates
from studio.teachers import ORACLES
from studio.teachers.mirror import MirrorEnv


def place(env, objects, ee_x: float, ee_z: float) -> None:
    """Put the end effector and ``objects`` [(kind, x, y)] on the belt (nothing else on it)."""
    vector = np.zeros(belt.STATE_SIZE)
    vector[:2] = ee_x, ee_z
    for i, obj in enumerate(objects):
        vector[2 + 3 * i : 5 + 3 * i] = obj
    env.unwrapped.set_state(vector)


def hold(ee_x: float, ee_z: float) -> np.ndarray:
    """The action that keeps the end effector where it is."""
    return np.array([belt.action_from_x(ee_x), ee_z], np.float32)


def run_episode(env, seed: int, choose) -> dict:
    env.reset(seed=seed)
    done, info = False, {}
    while not done:
        _, _, terminated, truncated, info = env.step(choose())
        done = terminated or truncated
    return info


def test_an_object_leaving_the_camera_window_reaches_the_working_line_30_steps_later():
    assert belt.TRAVEL_STEPS == 30
    assert belt.TRAVEL_STEPS / belt.Conveyor.metadata["render_fps"] == 1.5  # the paper's delay
    for start in (200.0, 201.3, 238.9):
        env = make_env("conveyor")
        env.reset(seed=0)
        place(env, [(belt.ORANGE, 120.0, start)], ee_x=120.0, ee_z=-1.0)
        left_window = crossed = None
        for step in range(1, 80):
            _, reward, _, _, info = env.step(hold(120.0, -1.0))
            if left_window is None and env.unwrapped.objects[0][2] >= belt.CAMERA_ROWS:
                left_window = step
            if crossed is None and info["oranges_total"] == 1:
                crossed = step
                assert reward == 1.0
        assert crossed - left_window == belt.TRAVEL_STEPS


def test_at_most_one_object_is_out_of_sight_between_the_window_and_the_working_line():
    """What the policy must remember is one object (its kind and x), not a queue of them."""
    env = make_env("conveyor")
    most = 0
    for seed in range(3):
        env.reset(seed=seed)
        for _ in range(600):
            env.step(np.zeros(2, np.float32))
            hidden = [y for _, _, y in env.unwrapped.upcoming() if y >= belt.CAMERA_ROWS]
            most = max(most, len(hidden))
    assert most == 1


@pytest.mark.parametrize(
    "kind, dx, z, reward, counts",
    [
        (belt.ORANGE, 0.0, -1.0, 1.0, {"oranges_selected": 1, "oranges_total": 1}),
        (belt.ORANGE, 23.0, -1.0, 1.0, {"oranges_selected": 1, "oranges_total": 1}),  # the discs overlap
        (belt.ORANGE, 0.0, 1.0, -1.0, {"oranges_selected": 0, "oranges_total": 1}),  # lifted: missed
        (belt.ORANGE, 25.0, -1.0, -1.0, {"oranges_selected": 0, "oranges_total": 1}),  # beside it: missed
        (belt.PEAR, 0.0, 1.0, 0.0, {"pears_rejected": 1, "pears_total": 1, "pears_touched": 0}),
        (belt.PEAR, 0.0, -1.0, -1.0, {"pears_rejected": 0, "pears_total": 1, "pears_touched": 1}),
        (belt.PEAR, 60.0, -1.0, 0.0, {"pears_rejected": 0, "pears_total": 1, "pears_touched": 0}),  # low, beside: not rejected
    ],
)
def test_success_rules(kind, dx, z, reward, counts):
    env = make_env("conveyor")
    env.reset(seed=0)
    place(env, [(kind, 100.0, belt.WORK_LINE - 1.0)], ee_x=100.0 + dx, ee_z=z)
    _, got, _, _, info = env.step(hold(100.0 + dx, z))
    assert got == reward
    for key, value in counts.items():
        assert info[key] == value, key
    _, later, _, _, after = env.step(hold(100.0 + dx, z))  # judged once
    assert later == 0.0 and {k: after[k] for k in counts} == counts


def test_the_end_effector_moves_toward_its_target_at_a_bounded_speed():
    env = make_env("conveyor")
    env.reset(seed=0)
    place(env, [], ee_x=belt.X_MIN, ee_z=-1.0)
    env.step(np.array([1.0, 1.0], np.float32))
    assert env.unwrapped.ee_x == belt.X_MIN + belt.EE_SPEED and env.unwrapped.ee_z == -1.0 + belt.Z_SPEED
    for _ in range(20):
        env.step(np.array([1.0, 1.0], np.float32))
    assert env.unwrapped.ee_x == belt.X_MAX and env.unwrapped.ee_z == 1.0


def blob(obs: np.ndarray, columns: slice) -> np.ndarray:
    """The gray values brighter than the belt in ``columns`` of the 64x64 observation."""
    part = obs[:, columns]
    return part[part > belt.BELT_COLOR[0] / 255 + 0.08]


def test_an_orange_and_a_pear_look_different_at_64x64():
    env = make_env("conveyor")
    env.reset(seed=0)
    place(env, [(belt.ORANGE, 60.0, 120.0), (belt.PEAR, 180.0, 120.0)], ee_x=120.0, ee_z=-1.0)
    obs, *_ = env.step(hold(120.0, -1.0))
    assert obs.shape == (64, 64)
    orange, pear = blob(obs, slice(0, 32)), blob(obs, slice(32, 64))
    assert 40 <= orange.size and pear.size > 1.4 * orange.size  # the pear is bigger
    assert np.mean(pear) - np.mean(orange) > 0.15  # and brighter
    assert np.max(orange) < np.median(pear) - 0.2  # an orange is nowhere as bright as most of a pear


def test_the_agent_sees_only_the_camera_window_and_the_person_sees_the_arm():
    env = make_env("conveyor")
    env.reset(seed=3)
    for _ in range(40):  # objects crossed and marked with their outcome below the window
        env.step(env.normalize_action(ORACLES["conveyor"](env.env)))
    assert any(outcome is not None for *_, outcome in env.unwrapped.objects)
    views, scenes = [], []
    for ee_x, ee_z in ((belt.X_MIN, -1.0), (belt.X_MAX, 1.0), (120.0, -0.2)):
        env.unwrapped.ee_x, env.unwrapped.ee_z = ee_x, ee_z
        scene = env.unwrapped.render()
        scenes.append(scene)
        views.append(belt.crop_camera_window(scene))
    assert scenes[0].shape == (belt.HEIGHT, belt.WIDTH, 3) and views[0].shape == (belt.CAMERA_ROWS, belt.WIDTH, 3)
    for view, scene in zip(views[1:], scenes[1:]):
        np.testing.assert_array_equal(view, views[0])  # the end effector is not in the agent's frame
        assert not np.array_equal(scene, scenes[0])  # but the person sees it move
    obs, *_ = env.step(np.zeros(2, np.float32))
    assert env.last_frame.shape == (belt.HEIGHT, belt.WIDTH, 3)
    from studio.envs import to_observation

    np.testing.assert_allclose(obs, to_observation(env.last_frame[: belt.CAMERA_ROWS]), atol=1e-6)


def test_pears_can_be_turned_off_through_gym_make():
    def kinds(env) -> set:
        env.reset(seed=0)
        seen = set()
        for _ in range(300):
            state, *_ = env.step(np.zeros(2, np.float32))
            seen |= set(state[2::3].astype(int).tolist())
            assert len(env.unwrapped.objects) < belt.MAX_OBJECTS  # every object fits in the state vector
        return seen

    assert belt.PEAR in kinds(gym.make("studio/Conveyor-v0"))
    without = gym.make("studio/Conveyor-v0", pears=False)
    assert without.unwrapped.pears is False
    assert kinds(without) == {0, belt.ORANGE}


def test_pear_chance_sets_the_share_of_random_objects_that_are_pears():
    def spawned(env) -> list:
        env.reset(seed=0)
        seen = {}  # id -> the object (a list the belt moves), kept so that no id is reused
        for _ in range(600):
            env.step(np.zeros(2, np.float32))
            seen.update((id(obj), obj) for obj in env.unwrapped.objects)
        return [(obj[0], obj[1]) for obj in seen.values()]

    fixed = {round(belt.x_from_action(a), 6) for a in belt.FIXED_PATTERN}
    all_pears = spawned(gym.make("studio/Conveyor-v0", pear_chance=1.0))
    assert all(round(x, 6) in fixed for kind, x in all_pears if kind == belt.ORANGE)  # only the fixed pattern's oranges
    assert sum(kind == belt.PEAR for kind, _ in all_pears) >= 6
    assert not any(kind == belt.PEAR for kind, _ in spawned(gym.make("studio/Conveyor-v0", pear_chance=0.0)))
    with pytest.raises(ValueError, match="pear_chance"):
        gym.make("studio/Conveyor-v0", pear_chance=1.5)


def test_the_oracle_selects_oranges_and_rejects_pears_and_random_does_not():
    env = make_env("conveyor")
    oracle = ORACLES["conveyor"]
    taught = [run_episode(env, seed, lambda: env.normalize_action(oracle(env.env))) for seed in range(3)]
    rng = np.random.default_rng(0)
    random = [run_episode(env, seed, lambda: rng.uniform(-1, 1, 2).astype(np.float32)) for seed in range(3)]
    rates = success_rates(env, taught)
    assert sum(i["oranges_total"] for i in taught) >= 30 and sum(i["pears_total"] for i in taught) >= 6
    assert rates["orange_selection_rate"] >= 0.95 and rates["pear_rejection_rate"] >= 0.95
    assert success_rates(env, random)["orange_selection_rate"] < 0.3


def test_the_oracle_stays_until_an_object_has_passed_and_lifts_for_the_whole_approach_of_a_pear():
    env = make_env("conveyor")
    env.reset(seed=0)
    oracle = ORACLES["conveyor"]
    # an orange about to cross, a pear behind it (out of sight), an orange in the camera's window
    place(
        env,
        [
            (belt.ORANGE, 60.0, belt.WORK_LINE - 2.0),
            (belt.PEAR, 150.0, belt.WORK_LINE - 70.0),
            (belt.ORANGE, 200.0, belt.WORK_LINE - 140.0),
        ],
        ee_x=60.0,
        ee_z=-1.0,
    )
    targets = []
    for _ in range(40):
        action = oracle(env.env)
        targets.append(action)
        env.step(env.normalize_action(action))
    targets = np.array(targets)
    clear = lambda y, kind: math.ceil((y + belt.RADIUS[kind] + belt.EE_RADIUS) / belt.BELT_SPEED)  # steps to pass the disc
    first, pear = clear(2.0, belt.ORANGE), clear(70.0, belt.PEAR)
    assert (first, pear) == (7, 25)
    # on the first orange, on the belt, until it has passed the end effector (it is judged at step 1)
    assert (targets[:first, 1] == -1.0).all() and targets[:first, 0] == pytest.approx(belt.action_from_x(60.0))
    # then the pear is next: lifted, and already over the orange after it
    assert (targets[first:pear, 1] == 1.0).all() and targets[first:, 0] == pytest.approx(belt.action_from_x(200.0))
    assert (targets[pear:, 1] == -1.0).all()  # the pear has passed: back on the belt
    info = env.step(env.normalize_action(oracle(env.env)))[4]
    assert info["pears_rejected"] == 1 and info["oranges_selected"] == 2  # both oranges crossed by now


def test_the_oracle_reads_the_same_from_the_mirror():
    env = make_env("conveyor")
    mirror = MirrorEnv("conveyor")
    _, info = env.reset(seed=5)
    for _ in range(120):
        mirror.set_state(info["state"])
        action = ORACLES["conveyor"](env.env)
        np.testing.assert_array_equal(ORACLES["conveyor"](mirror.env), action)
        _, _, _, _, info = env.step(env.normalize_action(action))


def test_same_seed_same_belt():
    def trace(seed: int) -> list:
        env = make_env("conveyor")
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(1)
        states = [info["state"]]
        for _ in range(100):
            obs, _, _, _, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
            states.append(info["state"])
        return [np.stack(states), obs]

    a, b, c = trace(7), trace(7), trace(8)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])


def test_check_env():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(make_env("conveyor"))
        check_env(gym.make("studio/Conveyor-v0", render_mode="rgb_array", pears=False).unwrapped)


def test_success_rates_pool_the_episodes_counters():
    env = make_env("conveyor")
    finals = [
        {"oranges_selected": 3, "oranges_total": 4, "pears_rejected": 0, "pears_total": 0},
        {"oranges_selected": 0, "oranges_total": 4, "pears_rejected": 0, "pears_total": 0},
    ]
    assert success_rates(env, finals) == {"orange_selection_rate": 3 / 8, "pear_rejection_rate": None}
    assert success_rates(make_env("pendulum"), [{}]) == {}


def test_simulate_and_eval_report_the_rates(tmp_path):
    out = tmp_path / "run"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "studio.cli",
            "simulate",
            "--env",
            "conveyor",
            "--steps",
            "60",
            "--seeds",
            "1",
            "--eval-every",
            "30",
            "--eval-episodes",
            "1",
            "--episode-steps",
            "100",
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success_rates"] == ["orange_selection_rate", "pear_rejection_rate"]
    assert summary["oracle_return"] > summary["random_return"]
    for point in summary["curve"]:
        for name in summary["success_rates"]:  # the first evaluation episode has 3 oranges and 2 pears
            assert 0.0 <= point[name] <= 1.0
    assert summary["orange_selection_rate"] == summary["curve"][-1]["orange_selection_rate"]
    assert (out / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    evaluated = subprocess.run(
        [sys.executable, "-m", "studio.cli", "eval", str(out), "--episodes", "1"], capture_output=True, text=True, timeout=300
    )
    assert evaluated.returncode == 0, evaluated.stderr
    row = json.loads(evaluated.stdout)["policies"][0]
    assert row["orange_selection_rate"] == summary["orange_selection_rate"]  # the last evaluation, again
    assert row["pear_rejection_rate"] == summary["pear_rejection_rate"]
