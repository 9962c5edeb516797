"""`studio simulate` end to end: files, fields, reproducibility, learning direction, bad input."""

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from helpers import run_cli

from studio.core.config import DCoachConfig, SimulateConfig, TeacherConfig, WorldModelConfig
from studio.runs.simulate import run, run_seed

TINY = dict(
    env="pendulum",
    steps=60,
    eval_every=30,
    eval_episodes=1,
    episode_steps=30,
    world_model=WorldModelConfig(updates_per_step=0.5, min_transitions=20),
)


def test_cli_writes_valid_files(tmp_path):
    out = tmp_path / "run"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "studio.cli",
            "simulate",
            "--env",
            "pendulum",
            "--steps",
            "40",
            "--seeds",
            "2",
            "--eval-every",
            "20",
            "--eval-episodes",
            "1",
            "--episode-steps",
            "20",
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
    for key in (
        "env",
        "method",
        "arch",
        "seeds",
        "steps",
        "oracle_return",
        "random_return",
        "curve",
        "final_normalized_mean",
        "feedback_steps_mean",
        "wm_updates_per_step",
        "wall_seconds",
        "steps_per_second",
    ):
        assert key in summary, key
    assert summary["seeds"] == [0, 1] and summary["steps"] == 40 and summary["arch"] == "full"
    assert [p["step"] for p in summary["curve"]] == [0, 20, 40]
    point = summary["curve"][-1]
    assert point["return_min"] <= point["return_mean"] <= point["return_max"]
    expected = (point["return_mean"] - summary["random_return"]) / (summary["oracle_return"] - summary["random_return"])
    assert abs(point["normalized_mean"] - expected) < 1e-9
    assert summary["oracle_return"] > summary["random_return"]
    rows = list(csv.DictReader(open(out / "curves.csv")))
    assert len(rows) == 2 * 3 and {r["seed"] for r in rows} == {"0", "1"}
    last = [r for r in rows if int(r["step"]) == point["step"]]  # each seed's prediction quality, pooled in the summary
    assert np.mean([float(r["wm_eval_loss"]) for r in last]) == pytest.approx(point["wm_eval_loss"], rel=1e-3)
    assert np.mean([float(r["copy_eval_loss"]) for r in last]) == pytest.approx(point["copy_eval_loss"], rel=1e-3)
    assert (out / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "predictions.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_same_seed_same_curve():
    config = SimulateConfig(seeds=(3,), **TINY)
    a, b = run_seed(config, 3), run_seed(config, 3)
    assert a["curve"] == b["curve"] and a["feedback_steps"] == b["feedback_steps"]
    assert a["wm_updates"] == b["wm_updates"] > 0
    c = run_seed(config, 4)
    assert c["curve"] != a["curve"]


def test_parallel_workers_match_sequential_runs():
    config = SimulateConfig(seeds=(0, 1), **TINY)
    sequential, _ = run(config, show_progress=False)
    parallel, _ = run(SimulateConfig(seeds=(0, 1), workers=2, **TINY), show_progress=False)
    assert sequential["curve"] == parallel["curve"]


def steady_oracle(env):
    """A teacher who always wants 70 % of the maximum torque to the right: learnable from any features."""
    return np.array([-1.4], dtype=np.float32)


def test_corrections_bring_the_agent_to_the_teacher():
    """With a teacher that always speaks, corrections stop once the agent does what it wants;
    an agent that cannot learn (learning rate ~0) keeps being corrected."""
    config = dict(
        env="pendulum",
        steps=200,
        eval_every=200,
        eval_episodes=1,
        episode_steps=50,
        oracle="test_simulate:steady_oracle",
        teacher=TeacherConfig(alpha=1.0, decay=0.0),
        world_model=WorldModelConfig(updates_per_step=0.0),
    )
    learning = run_seed(SimulateConfig(dcoach=DCoachConfig(error_magnitude=0.2), **config), 0)
    frozen = run_seed(SimulateConfig(dcoach=DCoachConfig(error_magnitude=0.2, learning_rate=1e-12), **config), 0)
    assert frozen["feedback_steps"] > 150  # the untrained agent is off on (nearly) every step
    assert 1 <= learning["feedback_steps"] <= 10
    assert learning["episodes"][-1]["feedback_steps"] == 0


def _cli(*args):
    env = {**os.environ, "PYTHONPATH": os.path.dirname(__file__)}  # so that test_simulate:... oracles import
    return subprocess.run([sys.executable, "-m", "studio.cli", *args], capture_output=True, text=True, timeout=120, env=env)


def test_bad_arguments_exit_2_with_a_clear_message(tmp_path):
    cases = [
        (["simulate", "--env", "NoSuchEnv-v0", "--out", str(tmp_path)], "unknown env"),
        (["simulate", "--env", "CartPole-v1", "--out", str(tmp_path)], "Discrete action space"),
        (["simulate", "--arch", "huge", "--out", str(tmp_path)], "invalid choice"),
        (["simulate", "--steps", "0", "--out", str(tmp_path)], "--steps must be >= 1"),
        (["simulate", "--alpha", "2", "--out", str(tmp_path)], "--alpha must be in [0, 1]"),
        (["simulate", "--env", "Pendulum-v1", "--out", str(tmp_path)], "no oracle"),
        (["simulate", "--bogus-flag", "--out", str(tmp_path)], "unrecognized arguments"),
        (["simulate", "--first-seed", "-3", "--out", str(tmp_path)], "seeds must be >= 0"),
        (["simulate", "--env", "studio.envs.tasks:studio/SwingUpPendulum-v0", "--out", str(tmp_path)], "no oracle"),
        (["simulate", "--oracle", "test_simulate:broken_oracle", "--out", str(tmp_path)], "1 finite number"),
        (["simulate", "--oracle", "test_simulate:failing_oracle", "--out", str(tmp_path)], "ZeroDivisionError"),
        (["simulate", "--learner-costs", str(tmp_path.parent / "no-such-costs.json"), "--out", str(tmp_path)], "cannot be read"),
    ]
    # the real entry point once, as a process; the rest in this process (helpers.run_cli)
    result = _cli(*cases[0][0])
    assert result.returncode == 2 and cases[0][1] in result.stderr and "Traceback" not in result.stderr, result.stderr
    for args, message in cases[1:]:
        result = run_cli(*args)
        assert result.returncode == 2, (args, result.stderr)
        assert message in result.stderr, (args, result.stderr)
    assert not any(tmp_path.iterdir())  # nothing written
    a_file = tmp_path / "taken"
    a_file.write_text("x")
    result = run_cli("simulate", "--steps", "5", "--out", str(a_file))
    assert result.returncode == 2 and "is a file" in result.stderr and a_file.read_text() == "x"


def broken_oracle(env):
    return np.zeros(2)  # the pendulum has one action dimension


def failing_oracle(env):
    return 1 / 0


def test_help_explains():
    result = _cli("simulate", "--help")
    assert result.returncode == 0 and "summary.json" in result.stdout and "--wm-updates-per-step" in result.stdout
    from studio import __version__

    version = _cli("--version")
    assert version.returncode == 0 and version.stdout.strip() == f"studio {__version__}"


def test_every_architecture_and_schedule_runs_and_trains_what_it_should():
    import dataclasses

    from studio.core.config import ModelConfig

    for arch, schedule in (("mless", "continuous"), ("dpl", "continuous"), ("full", "episode_end")):
        world_model = WorldModelConfig(updates_per_step=0.5, min_transitions=20, schedule=schedule, episode_end_iterations=5)
        config = dataclasses.replace(SimulateConfig(seeds=(0,), **TINY), model=ModelConfig(arch=arch), world_model=world_model)
        result = run_seed(config, 0)
        assert len(result["curve"]) == 3
        if arch == "dpl":
            assert result["wm_updates"] == 0  # DPL never trains the transition model
        elif schedule == "episode_end":
            assert result["wm_updates"] == 5 * len(result["episodes"])  # one burst after each episode
        else:
            assert result["wm_updates"] > 0


def test_a_custom_env_with_its_own_oracle():
    config = SimulateConfig(
        env="Pendulum-v1",
        oracle="studio.teachers.oracles:pendulum_oracle",
        steps=20,
        eval_every=20,
        eval_episodes=1,
        episode_steps=20,
        seeds=(0,),
    )
    summary, _ = run(config, show_progress=False)
    assert summary["oracle_return"] > summary["random_return"]
    assert summary["feedback_steps_mean"] > 0


def test_an_actor_lag_acts_on_old_weights_and_stays_reproducible():
    """With --actor-lag the agent acts on the weights of a few steps ago (as serve's actor acts on
    the last published snapshot): the corrections it earns differ, and a rerun is identical."""
    from studio.runtime.seed_run import SeedRun
    from studio.teachers import Correction

    config = SimulateConfig(**TINY, actor_lag=3)
    run = SeedRun(config, 0)
    try:
        assert run.acting is not run.network
        for _ in range(10):
            run.begin_step()
            run.finish_step(Correction(np.ones(1, np.float32)))
        # the acting copy holds the weights of 4 steps ago, not the learner's current ones
        current = run.network.policy.layers[1].weight
        assert not np.allclose(run.acting.policy.layers[1].weight.detach().numpy(), current.detach().numpy())
    finally:
        run.close()
    lagged = [run_seed(SimulateConfig(**TINY, actor_lag=3), 0)["curve"] for _ in range(2)]
    assert lagged[0] == lagged[1]


def test_prediction_quality_is_measured_beside_its_two_baselines():
    from studio.learners.world_model import PredictionQuality

    quality = PredictionQuality()
    frames = [np.full((2, 2), v) for v in (0.0, 0.2, 0.4)]
    quality.add(frames[0], frames[1], frames[1])  # a perfect prediction
    quality.add(frames[1], frames[1], frames[2])  # the copy
    losses = quality.losses()
    assert losses["wm_eval_loss"] == pytest.approx(0.5 * 0.04)
    assert losses["copy_eval_loss"] == pytest.approx(0.04)
    assert losses["mean_eval_loss"] == pytest.approx(0.01)  # next frames 0.2 and 0.4 around their mean 0.3
    assert PredictionQuality().losses()["wm_eval_loss"] is None
    reconstruction = PredictionQuality(reconstructs=True)  # M-less: its target is the current frame
    reconstruction.add(frames[0], frames[0], frames[1])
    assert reconstruction.losses()["wm_eval_loss"] == 0.0


def test_measuring_the_predictions_leaves_the_evaluation_returns_alone():
    from studio.core.config import SimulateConfig
    from studio.envs import make_env
    from studio.learners.world_model import PredictionQuality
    from studio.model import Network
    from studio.runtime.evaluation import evaluate_policy

    config = SimulateConfig(env="mountaincar", episode_steps=30)
    env = make_env("mountaincar", episode_steps=30)
    torch.manual_seed(0)
    network = Network(config.model, env.action_dim)
    quality = PredictionQuality()
    assert evaluate_policy(network, env, 2, config) == evaluate_policy(network, env, 2, config, quality=quality)
    assert quality.count == 60 and quality.losses()["copy_eval_loss"] > 0
