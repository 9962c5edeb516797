"""The simulated teacher's mistakes: what each method's mistake does to the answer, at what rate,
in runs of what length; that they leave the random stream (and so every mistake-free run)
untouched; and that a lockstep session taught by `studio teach` with mistakes is still the
simulate run, its steps flagged where the teacher erred."""

import dataclasses
import threading
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import free_port

from studio.core.config import TeacherConfig, WorldModelConfig, override, serve_config, task_defaults
from studio.core.errors import StudioError
from studio.teachers import SimulatedTeacher
from studio.teachers.simulated import ErrorModel

DRAWS = 20_000


def _stub_env(action):
    """An env whose oracle wants ``action`` (normalised units) every step."""
    return SimpleNamespace(env=None, normalize_action=lambda a: np.asarray(a, np.float32)), (lambda _: np.asarray(action, np.float32))


def _answers(method, teacher_action, agent_action, draws=DRAWS, seed=0, **config):
    env, oracle = _stub_env(teacher_action)
    teacher = SimulatedTeacher(
        oracle=oracle, config=TeacherConfig(**{"alpha": 1.0, "decay": 0.0, **config}), rng=np.random.default_rng(seed), method=method
    )
    agent = np.asarray(agent_action, np.float32)
    return [teacher.correct(env, agent, t) for t in range(draws)], teacher


def _within(rate, p, n, sigmas=4.0):
    return abs(rate - p) <= sigmas * np.sqrt(p * (1 - p) / n)


def test_a_dcoach_mistake_flips_the_sign_at_the_stated_rate():
    answers, _ = _answers("dcoach", [0.8, -0.8], [0.0, 0.0], error_prob=0.2)  # right: h = (+1, -1)
    h = np.stack([a.h for a in answers])
    flipped = h == -np.array([1.0, -1.0])
    assert np.all(np.abs(h) == 1)  # a mistake flips a sign, it never silences one
    for dim in range(2):  # each dimension errs on its own
        assert _within(flipped[:, dim].mean(), 0.2, DRAWS)
    assert [a.erred for a in answers] == flipped.any(axis=1).tolist()


def test_a_dcoach_sign_inside_the_dead_band_is_never_a_mistake():
    answers, _ = _answers("dcoach", [0.05], [0.0], draws=2000, error_prob=1.0)
    assert all(a.h[0] == 0 and not a.erred for a in answers)


def test_an_hg_dagger_mistake_mirrors_the_demonstration_about_the_agents_action():
    answers, _ = _answers("hg_dagger", [0.6], [0.1], error_prob=0.3)
    actions = np.array([a.action[0] for a in answers])
    erred = np.array([a.erred for a in answers])
    assert np.all(np.isclose(actions, 0.6) | np.isclose(actions, -0.4))  # -0.4 = 2 * 0.1 - 0.6
    np.testing.assert_array_equal(erred, np.isclose(actions, -0.4))
    assert _within(erred.mean(), 0.3, DRAWS)
    clipped, _ = _answers("hg_dagger", [0.6], [-0.7], draws=50, error_prob=1.0)
    assert all(a.action[0] == -1.0 and a.erred for a in clipped)  # 2 * -0.7 - 0.6 = -2, clipped to the bound


def test_a_dagger_mistake_mirrors_the_demonstration_about_zero():
    answers, _ = _answers("dagger", [0.6, -0.25], [0.6, -0.25], error_prob=0.1)  # DAgger labels even a perfect agent
    actions = np.stack([a.action for a in answers])
    erred = np.array([a.erred for a in answers])
    np.testing.assert_array_equal(actions[erred], np.tile([-0.6, 0.25], (erred.sum(), 1)).astype(np.float32))
    np.testing.assert_array_equal(actions[~erred], np.tile([0.6, -0.25], ((~erred).sum(), 1)).astype(np.float32))
    assert _within(erred.mean(), 0.1, DRAWS)


def test_demonstration_noise_is_imprecision_not_a_mistake():
    answers, _ = _answers("dagger", [0.2], [0.0], demo_noise=0.1)
    offsets = np.array([a.action[0] for a in answers]) - np.float32(0.2)
    assert not any(a.erred for a in answers)
    assert abs(offsets.mean()) < 4 * 0.1 / np.sqrt(DRAWS) and offsets.std() == pytest.approx(0.1, rel=0.03)
    edge, _ = _answers("hg_dagger", [1.0], [0.0], draws=2000, demo_noise=0.5)
    assert max(a.action[0] for a in edge) == 1.0  # clipped to the action bounds
    dcoach, _ = _answers("dcoach", [0.8], [0.0], draws=200, demo_noise=0.5, error_prob=0.2)
    plain, _ = _answers("dcoach", [0.8], [0.0], draws=200, error_prob=0.2)
    assert [a.h.tolist() for a in dcoach] == [a.h.tolist() for a in plain]  # D-COACH gives no demonstrations


def _run_lengths(erring: np.ndarray) -> np.ndarray:
    edges = np.diff(np.r_[0, erring.astype(np.int8), 0])
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


@pytest.mark.parametrize("p, length", [(0.2, 20.0), (0.3, 5.0)])
def test_bursts_have_the_stated_mean_length_and_long_run_rate(p, length):
    model = ErrorModel(TeacherConfig(error_prob=p, error_model="burst", error_burst_steps=length))
    rng = np.random.default_rng(1)
    n = 200_000
    erring = np.array([model.advance(rng.random(1), t)[0] for t in range(n)])
    runs = _run_lengths(erring)
    # a Markov chain's mean converges slower than independent draws: its variance is larger by (1 + rho) / (1 - rho)
    rho = 1 - 1 / length - p / (length * (1 - p))
    assert abs(erring.mean() - p) <= 4 * np.sqrt(p * (1 - p) / n * (1 + rho) / (1 - rho))
    assert abs(runs.mean() - length) <= 4 * runs.std() / np.sqrt(len(runs))
    steps = np.array([ErrorModel(TeacherConfig(error_prob=p)).advance(rng.random(1), t)[0] for t in range(n)])
    assert abs(_run_lengths(steps).mean() - 1 / (1 - p)) < 0.05  # per step: runs of 1 / (1 - p) only


def test_in_bursts_a_dcoach_teachers_given_signs_err_at_the_long_run_rate():
    answers, _ = _answers("dcoach", [0.8], [0.0], draws=100_000, error_prob=0.2, error_model="burst", error_burst_steps=10, alpha=0.5)
    given = np.array([a.h[0] != 0 for a in answers])
    erred = np.array([a.erred for a in answers])
    assert given.mean() == pytest.approx(0.5, abs=0.01)
    assert erred[given].mean() == pytest.approx(0.2, abs=0.02) and not erred[~given].any()


def test_a_teacher_who_stops_erring_makes_no_mistake_after_the_step():
    for model in ("step", "burst"):
        answers, _ = _answers("hg_dagger", [0.6], [0.1], draws=2000, error_prob=0.3, error_model=model, error_until_step=1000)
        erred = np.array([a.erred for a in answers])
        assert erred[:1000].mean() > 0.15 and not erred[1000:].any()


def test_mistakes_never_move_the_random_stream_and_off_they_change_nothing():
    env, oracle = _stub_env([0.6])
    agents = np.random.default_rng(5).uniform(-1, 1, (300, 1)).astype(np.float32)
    for method in ("dcoach", "hg_dagger", "dagger"):
        runs = {}
        for name, config in {
            "default": {},
            "step": {"error_prob": 0.3},
            "burst": {"error_prob": 0.3, "error_model": "burst"},
            "burst off": {"error_model": "burst", "error_until_step": 0},
            "until 0": {"error_prob": 0.3, "error_until_step": 0},
        }.items():
            teacher = SimulatedTeacher(
                oracle=oracle, config=TeacherConfig(alpha=0.6, decay=1e-3, **config), rng=np.random.default_rng(7), method=method
            )
            answers = [teacher.correct(env, a, t) for t, a in enumerate(agents)]
            runs[name] = (
                [(a.h.tolist(), None if a.action is None else a.action.tolist()) for a in answers],
                teacher.rng.bit_generator.state,
            )
        assert len({str(state) for _, state in runs.values()}) == 1  # the same draws, whatever the mistakes
        assert runs["burst off"][0] == runs["until 0"][0] == runs["default"][0] != runs["step"][0]


@pytest.mark.parametrize(
    "values, message",
    [
        ({"error_model": "sometimes"}, "--error-model"),
        ({"error_model": "burst", "error_prob": 0.99, "error_burst_steps": 20}, "L / (L + 1)"),
        ({"error_burst_steps": 0.5}, "--error-burst-steps"),
        ({"demo_noise": -0.1}, "--demo-noise"),
        ({"error_until_step": -1}, "--error-until-step"),
    ],
)
def test_bad_mistake_settings_are_refused(values, message):
    with pytest.raises(StudioError, match=message.replace("(", r"\(").replace(")", r"\)").replace("+", r"\+")):
        TeacherConfig(**values)


@pytest.mark.parametrize(
    "method, mistakes",
    [
        ("dcoach", {"error_prob": 0.3}),
        ("hg_dagger", {"error_prob": 0.3, "error_model": "burst", "error_burst_steps": 4.0, "demo_noise": 0.1}),
    ],
)
def test_lockstep_with_a_mistaken_teacher_is_the_simulate_run_and_records_the_mistakes(tmp_path, method, mistakes):
    from studio.runs.serve import StudioServer
    from studio.runs.simulate import run_seed
    from studio.runs.teach import TeachOptions, teach
    from studio.sessions.recorder import read_steps

    config = serve_config(
        env="pendulum",
        method=method,
        seed=2,
        sessions_dir=str(tmp_path / "sessions"),
        clock="lockstep",
        allow_scripted_teacher=True,
        steps=80,
        episode_steps=40,
        eval_every=40,
        eval_episodes=1,
        world_model=WorldModelConfig(updates_per_step=0.5, min_transitions=20),
    )
    config = dataclasses.replace(config, imitation=dataclasses.replace(config.imitation, episode_end_iterations=20))
    port = free_port()
    with StudioServer(config, api_port=port, browser_ui=False) as server:
        codes = []
        client = threading.Thread(
            target=lambda: codes.append(teach(TeachOptions(url=f"http://127.0.0.1:{port}", teacher=mistakes, quiet=True, wait_seconds=30)))
        )
        client.start()
        client.join(timeout=300)
        assert codes == [0]
        assert server.session.wait(timeout=60)
        session = server.session
    simulate = dataclasses.replace(config.simulate_config(), teacher=override(task_defaults("pendulum").teacher, **mistakes))
    expected = run_seed(simulate, 2)
    evaluations = [e for e in session.evaluations]
    assert [e["returns"] for e in evaluations] == [p["returns"] for p in expected["curve"]]
    assert [e["mistakes"] for e in evaluations] == [p["mistakes"] for p in expected["curve"]]
    steps = read_steps(session.folder)
    assert steps["teacher_erred"].dtype == bool and steps["teacher_erred"].sum() == expected["mistakes"] > 0
    given = np.any(steps["h"] != 0, axis=1) | np.any(np.isfinite(steps["teacher_action"]), axis=1)
    assert not steps["teacher_erred"][~given].any()  # only an answer can be a mistake


def test_the_summary_counts_mistakes_per_evaluation_interval_and_in_all():
    from studio.core.config import SimulateConfig
    from studio.runs.simulate import summarize

    def result(mistakes):
        curve = [{"step": s, "returns": [0.0], "mistakes": m} for s, m in zip((0, 10, 20), mistakes)]
        return {"curve": curve, "feedback_steps": 5, "mistakes": sum(mistakes), "wm_updates": 0, "wall_seconds": 1.0}

    summary = summarize(
        SimulateConfig(steps=20, seeds=(0, 1)), {"oracle_return": 1.0, "random_return": 0.0}, [result((0, 3, 1)), result((0, 5, 0))], 1.0
    )
    assert [p["mistakes_mean"] for p in summary["curve"]] == [0.0, 4.0, 0.5]
    assert summary["mistakes_mean"] == 4.5


def test_teach_refuses_bad_mistake_flags_before_connecting():
    import subprocess
    import sys

    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "studio.cli",
            "teach",
            "--url",
            "http://127.0.0.1:9",
            "--error-model",
            "burst",
            "--error-prob",
            "0.99",
            "--wait-seconds",
            "1",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and "--error-prob <=" in result.stderr and "Traceback" not in result.stderr, result.stderr
