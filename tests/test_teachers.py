"""Oracles solve their tasks from the true state; the simulated teacher's feedback statistics."""

import math

import numpy as np
import pytest

from studio.core.config import TeacherConfig
from studio.core.errors import StudioError
from studio.envs import make_env
from studio.teachers import ORACLES, SimulatedTeacher, load_oracle


def _run_oracle(name: str, seed: int, *, episode_steps: int | None = None, oracle=None):
    env = make_env(name, episode_steps=episode_steps)
    env.reset(seed=seed)
    oracle = oracle or ORACLES[name]
    total, done, steps = 0.0, False, 0
    while not done:
        _, reward, terminated, truncated, _ = env.step(env.normalize_action(oracle(env.env)))
        total += reward
        steps += 1
        done = terminated or truncated
    return env, total, terminated, steps


def test_pendulum_oracle_swings_up_and_balances():
    for seed in range(3):
        env, total, _, _ = _run_oracle("pendulum", seed)
        theta, theta_dot = env.unwrapped.state
        angle = (theta + math.pi) % (2 * math.pi) - math.pi
        assert abs(angle) < 0.1 and abs(theta_dot) < 0.5  # upright and still at the end
        assert total > -500  # hanging still would be about -3950, random about -3200


def test_mountaincar_oracle_reaches_the_goal():
    for seed in range(3):
        _, total, reached, steps = _run_oracle("mountaincar", seed)
        assert reached and steps < 200 and total > 80


def test_carracing_oracle_drives_round_the_track():
    for seed in range(2):
        env, total, _, steps = _run_oracle("carracing", seed, episode_steps=250)
        assert steps == 250 and total > 200  # 240-330 on seeds 0-9, a lap (about 920) takes 600-900 steps
        assert env.unwrapped.tile_visited_count > 0.2 * len(env.unwrapped.track)
        assert all(wheel.tiles for wheel in env.unwrapped.car.wheels)  # still on the road
    _, standing, _, _ = _run_oracle("carracing", 0, episode_steps=100, oracle=lambda _: np.zeros(3))
    assert standing < 0  # only the start tile, then -0.1 a step


def test_carracing_oracle_is_deterministic_and_fast():
    import time

    env = make_env("carracing")
    env.reset(seed=3)
    for _ in range(60):
        env.step(env.normalize_action(ORACLES["carracing"](env.env)))
    first = ORACLES["carracing"](env.env)
    start = time.perf_counter()
    for _ in range(200):
        again = ORACLES["carracing"](env.env)
    assert (time.perf_counter() - start) / 200 < 1e-3
    np.testing.assert_array_equal(first, again)
    assert first.shape == (3,) and -1 <= first[0] <= 1 and 0 <= first[1] <= 1 and 0 <= first[2] <= 1


@pytest.mark.slow
def test_carracing_oracle_solves_full_episodes():
    for seed in range(3):
        _, total, finished, _ = _run_oracle("carracing", seed)
        assert finished and total > 900  # CarRacing counts 900 as solved


def _teacher(**kwargs) -> SimulatedTeacher:
    return SimulatedTeacher(oracle=ORACLES["pendulum"], config=TeacherConfig(**kwargs), rng=np.random.default_rng(0))


def test_feedback_points_from_the_agent_to_the_teacher():
    env = make_env("pendulum")
    env.reset(seed=0)
    teacher = _teacher(alpha=1.0, decay=0.0)
    wanted = teacher.teacher_action(env)
    h = teacher.feedback(env, wanted - 0.5, step=0)
    assert h[0] == 1.0
    h = teacher.feedback(env, wanted + 0.5, step=1)
    assert h[0] == -1.0
    assert teacher.feedback(env, wanted + 0.05, step=2)[0] == 0.0  # inside the dead band


def test_feedback_probability_decays_and_errors_flip_signs():
    env = make_env("pendulum")
    env.reset(seed=0)
    teacher = _teacher(alpha=0.8, decay=1e-3)
    wanted = teacher.teacher_action(env)
    early = np.mean([teacher.feedback(env, wanted - 0.5, 0)[0] != 0 for _ in range(2000)])
    late = np.mean([teacher.feedback(env, wanted - 0.5, 2000)[0] != 0 for _ in range(2000)])
    assert early == pytest.approx(0.8, abs=0.04)
    assert late == pytest.approx(0.8 * math.exp(-2.0), abs=0.03)
    liar = _teacher(alpha=1.0, decay=0.0, error_prob=1.0)
    assert liar.feedback(env, wanted - 0.5, 0)[0] == -1.0


def test_with_stages_the_feedback_probability_decays_from_the_stages_start():
    env = make_env("pendulum")
    env.reset(seed=0)
    teacher = _teacher(alpha=0.8, decay=1e-3)
    wanted = teacher.teacher_action(env)
    taught = np.array([True])

    def rate(step, stage_start):
        return np.mean([teacher.correct(env, wanted - 0.5, step, taught, stage_start).h[0] != 0 for _ in range(2000)])

    assert rate(5000, 0) == pytest.approx(0.8 * math.exp(-5.0), abs=0.02)  # a whole session: little is left
    assert rate(5000, 5000) == pytest.approx(0.8, abs=0.04)  # a stage that begins now: the full rate again
    assert rate(7000, 5000) == pytest.approx(0.8 * math.exp(-2.0), abs=0.03)


def test_delay_judges_what_the_teacher_saw_earlier():
    env = make_env("pendulum")
    env.reset(seed=0)
    teacher = _teacher(alpha=1.0, decay=0.0, delay=2)
    wanted = teacher.teacher_action(env)
    answers = [teacher.feedback(env, wanted + offset, t)[0] for t, offset in enumerate([-0.5, 0.5, 0.0, 0.0])]
    assert answers == [0.0, 0.0, 1.0, -1.0]  # silent while reacting, then about steps 0 and 1
    teacher.reset()
    assert teacher.feedback(env, wanted - 0.5, 5)[0] == 0.0  # a new episode starts a new delay


def test_custom_oracle_by_module_path():
    assert load_oracle("studio.teachers.oracles:pendulum_oracle", "Pendulum-v1") is ORACLES["pendulum"]
    with pytest.raises(StudioError, match="no oracle"):
        load_oracle(None, "Pendulum-v1")
    with pytest.raises(StudioError, match="cannot import"):
        load_oracle("no_such_module:f", "pendulum")
    with pytest.raises(StudioError, match="no function"):
        load_oracle("studio.teachers.oracles:nothing", "pendulum")


@pytest.mark.parametrize("task", ["pendulum", "mountaincar", "carracing"])
def test_a_mirror_env_gives_the_oracle_exactly_what_the_real_env_does(task):
    """`studio teach` rebuilds the server's env from the state it receives: the oracle's answers
    must be bit-identical to the ones on the real env, step after step."""
    import json

    from studio.teachers.mirror import MirrorEnv, teacher_context

    env, mirror, oracle = make_env(task), MirrorEnv(task), ORACLES[task]
    _, info = env.reset(seed=3)
    mirror.set_context(json.loads(json.dumps(teacher_context(env))))  # through JSON, as over the websocket
    rng = np.random.default_rng(0)
    for _ in range(60):
        mirror.set_state(json.loads(json.dumps([float(v) for v in info["state"]])))
        np.testing.assert_array_equal(mirror.normalize_action(oracle(mirror.env)), env.normalize_action(oracle(env.env)))
        _, _, _, _, info = env.step(rng.uniform(-1, 1, env.action_dim).astype(np.float32))
    env.close()
    mirror.close()
