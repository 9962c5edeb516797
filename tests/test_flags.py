"""The flags built from the configs: help from the field docstrings, per-task defaults, the configs back."""

import argparse
import contextlib
import io
import subprocess
import sys

import pytest

from studio.cli import build_parser
from studio.core import flags
from studio.core.config import DCoachConfig, ModelConfig, SimulateConfig, TeacherConfig, WorldModelConfig, serve_config, task_defaults


def _help(*command: str) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        build_parser().parse_args([*command, "--help"])
    return " ".join(out.getvalue().split())


def test_field_docstrings_are_read_from_the_source():
    docs = flags.field_docs(TeacherConfig)
    assert docs["alpha"] == "Feedback probability at t = 0."
    assert docs["decay"].startswith("lambda: the probability decays")
    assert "\n" not in docs["error_prob"] and "  " not in docs["error_prob"]


def test_simulate_help_is_the_config_docstrings_with_each_tasks_defaults():
    text = _help("simulate")
    for cls in (ModelConfig, DCoachConfig, TeacherConfig):
        for field in ("arch", "error_magnitude", "deadband"):
            if field in flags.field_docs(cls):
                assert flags.field_docs(cls)[field].replace("``", "") in text, field
    assert "Corrections kept for replay. (default: 1000; pendulum 5000, carracing 2000, lunarlander 2000)" in text
    assert "(default: 3e-4; mountaincar 7e-4, carracing 1e-4)" in text  # --beta-decay: car racing's is not its lambda
    assert "(default: None)" not in text and "(default: False)" not in text


def test_parsed_flags_build_the_configs_over_the_task_defaults():
    parser = argparse.ArgumentParser()
    flags.add_group(parser, flags.DCOACH)
    flags.add_group(parser, flags.MODEL)
    args = parser.parse_args(["--replay-every", "3", "--lstm-actions", "off"])
    dcoach = flags.build(args, flags.DCOACH, task_defaults("pendulum").dcoach)
    assert dcoach.replay_every == 3 and dcoach.buffer_capacity == 5000 and dcoach.error_magnitude == 0.5
    assert flags.build(args, flags.MODEL) == ModelConfig(lstm_actions=False)


def test_the_conveyor_starts_with_a_recalling_world_model_and_a_flag_undoes_it():
    from studio.core.errors import StudioError

    def simulate_config(*extra):
        args = build_parser().parse_args(["simulate", "--env", "conveyor", "--out", "x", *extra])
        defaults = task_defaults("conveyor")
        return (flags.build(args, flags.MODEL, defaults.model), flags.build(args, flags.WORLD_MODEL, defaults.world_model))

    model, world_model = simulate_config()
    assert model.recall_steps == 32 and world_model.sequence_length == 36 and world_model.recall_weight == 4.0
    model, world_model = simulate_config("--recall-steps", "0", "--tau", "10")  # the paper's network
    assert model == ModelConfig() and world_model.sequence_length == 10
    assert "(default: 10; conveyor 36)" in _help("simulate")
    with pytest.raises(StudioError, match="--tau above it"):
        SimulateConfig(env="conveyor", model=ModelConfig(recall_steps=32), world_model=WorldModelConfig(sequence_length=10))
    model, world_model = simulate_config("--arch", "mless", "--tau", "10")  # M-less recalls nothing: no --tau to match
    SimulateConfig(env="conveyor", model=model, world_model=world_model)
    config = serve_config(env="conveyor")  # a served session starts from the task's world model too
    assert config.model.recall_steps == 32 and config.world_model.sequence_length == 36


def test_the_cli_builds_its_parser_without_torch():
    code = "import sys; from studio.cli import build_parser; build_parser(); assert 'torch' not in sys.modules"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


def test_car_racing_starts_with_the_motion_target_and_a_flag_gives_the_papers():
    def model(env, *extra):
        args = build_parser().parse_args(["simulate", "--env", env, "--out", "x", *extra])
        return flags.build(args, flags.MODEL, task_defaults(env).model)

    assert model("carracing").wm_target == "motion"
    assert model("carracing", "--wm-target", "frame").wm_target == "frame"
    assert model("pendulum").wm_target == "frame"
    assert "carracing motion" in _help("simulate")


def test_the_world_model_iterates_on_ten_sequences_of_two_predictions_and_flags_give_the_papers_twenty():
    from studio.core.errors import StudioError
    from studio.learners.world_model import WorldModelTrainer
    from studio.model import Network

    def world_model(*extra):
        args = build_parser().parse_args(["simulate", "--env", "pendulum", "--out", "x", *extra])
        return flags.build(args, flags.WORLD_MODEL, task_defaults("pendulum").world_model)

    default, paper = world_model(), world_model("--wm-batch", "20", "--wm-targets", "1", "--wm-lr", "5e-4")
    assert (default.batch_sequences, default.targets, default.sampled_length) == (10, 2, 11)
    assert (paper.batch_sequences, paper.targets, paper.sampled_length, paper.learning_rate) == (20, 1, 10, 5e-4)
    assert world_model("--wm-loss", "all").sampled_length == 10  # every step predicts: no longer sequences
    for bad in (["--wm-targets", "0"], ["--wm-batch", "0"], ["--wm-lr", "-1"]):
        with pytest.raises(StudioError, match=bad[0]):
            world_model(*bad)

    import numpy as np
    import torch

    trainer = WorldModelTrainer(network=Network(ModelConfig(), action_dim=1), config=default, rng=np.random.default_rng(0))
    seen = []
    sample = trainer.buffer.sample
    trainer.buffer.sample = lambda batch, length, **kw: seen.append((batch, length)) or sample(batch, length, **kw)
    trainer.buffer.start_episode(np.zeros((64, 64), np.float32))
    for t in range(150):
        trainer.buffer.add(np.zeros(1, np.float32), np.full((64, 64), t / 150, np.float32))
    assert trainer.train(2) is not None and seen == [(10, 11), (10, 11)]
    assert torch.isfinite(torch.tensor(trainer.last_loss))
