"""Stages (studio.envs.stages): the switch at its step, what carries over, held and taught dims,
the records, and bad --stages values. Conveyor is the env that declares stages."""

import json
import time

import numpy as np
import pytest
import torch

from studio.cli import main
from studio.core.config import (
    CurriculumConfig,
    DCoachConfig,
    ImitationConfig,
    ModelConfig,
    SimulateConfig,
    TeacherConfig,
    WorldModelConfig,
    serve_config,
)
from studio.core.errors import StudioError
from studio.envs import make_env
from studio.envs.stages import Curriculum, Stage, declared_stages, parse_stages
from studio.model import Network
from studio.model.network import START_LIMIT
from studio.runs.simulate import summarize
from studio.runtime.seed_run import SeedRun
from studio.runtime.session import TeachingSession
from studio.sessions.recorder import read_steps
from studio.teachers import Correction, SimulatedTeacher, load_oracle

ORANGE, PEAR = 24, 16  # steps of each stage in the tiny runs
TINY = dict(
    env="conveyor",
    steps=ORANGE + PEAR,
    eval_every=100,
    eval_episodes=1,
    episode_steps=20,
    world_model=WorldModelConfig(updates_per_step=0.3, min_transitions=10),
    dcoach=DCoachConfig(replay_start=1),
    imitation=ImitationConfig(replay_start=1, episode_end_iterations=2),
)


def _config(keep="frozen", world_model="carry", head_start="fresh", **values) -> SimulateConfig:
    """The tiny two-stage run. Its 20-step episodes never bring a pear to the arm, so the teacher
    corrects the height only where the agent lifts it over an orange: with the default 'held' start
    (on the belt) it would never correct it at all, so these runs start the pear head 'fresh'."""
    curriculum = CurriculumConfig(stages=(("orange", ORANGE), ("pear", PEAR)), keep=keep, world_model=world_model, head_start=head_start)
    return SimulateConfig(**{**TINY, **values, "curriculum": curriculum})


def _weights(module: torch.nn.Module) -> dict:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _teach(run: SeedRun, config: SimulateConfig, at_pear=None) -> list[dict]:
    """run_seed's loop, keeping every step's stage, answer and outcome; ``at_pear(run)`` as the pear stage's first step begins."""
    teacher = SimulatedTeacher(
        oracle=load_oracle(None, config.env), config=config.teacher, rng=np.random.default_rng([run.seed, 3]), method=config.method
    )
    steps = []
    while not run.done:
        agent_action = run.begin_step()
        stage = run.stage
        if at_pear is not None and run.step == ORANGE + 1:
            at_pear(run)
        correction = teacher.correct(run.env, agent_action, run.step - 1, run.taught)
        outcome = run.finish_step(correction)
        steps.append({**outcome._asdict(), "step": run.step, "stage": stage, "agent": agent_action, "correction": correction})
        if outcome.episode_end is not None:
            teacher.reset()
    return steps


@pytest.fixture(scope="module")
def frozen_carry():
    """A D-COACH run through both stages: weights before and after the switch step, and at the end."""
    config = _config()
    run = SeedRun(config, 0)
    seen = {}
    steps = _teach(run, config, lambda run: seen.update(x_head=_weights(run.network.policy.heads[0])))
    seen.update(steps=steps, x_head_end=_weights(run.network.policy.heads[0]), run=run, result=run.close())
    return seen


def test_the_switch_happens_at_the_stated_step_and_ends_the_episode(frozen_carry):
    steps, run = frozen_carry["steps"], frozen_carry["run"]
    assert [s["stage"] for s in steps] == [0] * ORANGE + [1] * PEAR
    switch = steps[ORANGE - 1]
    assert switch["episode_end"] is not None and switch["terminal"]["truncated"]  # 24 is not a multiple of 20
    assert switch["evaluated"]["step"] == ORANGE and switch["evaluated"]["stage"] == "orange"
    assert run.env.unwrapped.pears and run.eval_env.unwrapped.pears  # the pear stage's env
    curve = frozen_carry["result"]["curve"]
    assert [(p["step"], p["stage"]) for p in curve] == [(0, "orange"), (ORANGE, "orange"), (ORANGE + PEAR, "pear")]
    assert curve[1]["success_rates"]["pear_rejection_rate"] is None  # no pears in the orange stage


def test_held_dims_are_held_and_later_dims_wait(frozen_carry):
    orange = [s for s in frozen_carry["steps"] if s["stage"] == 0]
    assert all(s["agent"][1] == -1.0 and s["executed"][1] == -1.0 for s in orange)  # z on the belt
    pear = [s for s in frozen_carry["steps"] if s["stage"] == 1]
    assert len({round(float(s["agent"][1]), 6) for s in pear}) > 1  # z now the policy's


def test_the_teacher_corrects_only_the_taught_dims(frozen_carry):
    steps = frozen_carry["steps"]
    assert any(s["gave"] for s in steps)
    for s in steps:
        untaught = 1 - s["stage"]
        assert s["correction"].h[untaught] == 0
    assert any(s["correction"].h[0] != 0 for s in steps if s["stage"] == 0)
    assert any(s["correction"].h[1] != 0 for s in steps if s["stage"] == 1)


def test_frozen_keeps_the_x_head_while_the_z_head_learns(frozen_carry):
    run = frozen_carry["run"]
    assert run.learner.stage == 1 and run.learner.kept == ()
    assert _same(frozen_carry["x_head"], frozen_carry["x_head_end"])  # frozen through the pear stage
    assert len(run.learner.stage_buffers[1]) > 0  # the pear stage's corrections, in their own buffer


def test_the_pear_head_starts_where_the_height_was_held(frozen_carry):
    """The switch changes nothing the agent does: the new head's z is the orange stage's held -1
    (kept within START_LIMIT) on every state until a correction moves it; 'fresh' starts it anew."""
    stages = declared_stages(make_env("conveyor"))
    assert Curriculum(stages, 2).head_starts == (None, (-1.0,))
    assert Curriculum([stages[1]], 2).head_starts == (None,)  # a first stage keeps the reference start
    config = _config(head_start="held")
    run = SeedRun(config, 0)
    pear = [s for s in _teach(run, config) if s["stage"] == 1]
    run.close()
    assert all(s["agent"][1] == pytest.approx(-START_LIMIT) and s["executed"][1] < 0 for s in pear)  # on the belt
    assert not any(s["correction"].h[1] for s in pear)  # no pear came near: nothing to correct
    fresh = [s for s in frozen_carry["steps"] if s["stage"] == 1]
    assert any(s["correction"].h[1] for s in fresh)  # a fresh head lifts over oranges, and is told to lower
    states = torch.randn(64, ModelConfig().state_units)
    for head_start, low in (("held", True), ("fresh", False)):
        run = SeedRun(_config(head_start=head_start), 0)
        with torch.no_grad():
            z = run.network.policy(states)[:, 1]
        assert bool(torch.all(z == z[0]) and z[0] < -0.9) == low
        if not low:
            assert float(z.std()) > 0.05 and float(z.abs().mean()) < 0.9  # near the middle, varying with the state
        run.close()


def test_carry_and_reset_at_the_switch():
    """The switch step alone: carry leaves the world model's weights, reset draws them afresh."""
    for mode in ("carry", "reset"):
        config = _config(world_model=mode)
        run = SeedRun(config, 1)
        teacher = SimulatedTeacher(
            oracle=load_oracle(None, "conveyor"), config=config.teacher, rng=np.random.default_rng(3), method="dcoach"
        )
        while run.step < ORANGE - 1:
            run.finish_step(teacher.correct(run.env, run.begin_step(), run.step - 1, run.taught))
        run.begin_step()  # step 24, the orange stage's last: a chunk of world-model training may be under way
        run.world_model.sync()
        before = [p.detach().clone() for p in run.network.world_model_parameters()]
        optimizer = run.world_model.trainer.optimizer
        run.finish_step(Correction(np.zeros(2, np.float32)))
        after = list(run.network.world_model_parameters())
        shadow = list(run.world_model.shadow.world_model_parameters())
        if mode == "carry":
            assert all(torch.equal(a, b) for a, b in zip(before, after))
            assert run.world_model.trainer.optimizer is optimizer
        else:
            assert not any(torch.equal(a, b) for a, b in zip(before, after) if a.numel() > 1)
            assert all(torch.equal(a, b) for a, b in zip(after, shadow))  # both copies re-drawn alike
            assert run.world_model.trainer.optimizer is not optimizer and not run.world_model.trainer.optimizer.state
        run.close()


def test_learning_keeps_fitting_the_x_head_on_its_own_corrections():
    config = _config(keep="learning")
    run = SeedRun(config, 0)
    seen = {}
    _teach(run, config, lambda run: seen.update(x=_weights(run.network.policy.heads[0])))
    assert not _same(seen["x"], _weights(run.network.policy.heads[0]))
    assert run.learner.kept == (0,) and len(run.learner.stage_buffers[0]) > 0
    run.close()


def test_hg_dagger_demonstrates_the_taught_dims_only():
    stage = Curriculum(declared_stages(make_env("conveyor")), 2)
    teacher = SimulatedTeacher(
        oracle=lambda env: np.array([0.9, 0.9], np.float32),
        config=TeacherConfig(alpha=1.0, decay=0.0),
        rng=np.random.default_rng(0),
        method="hg_dagger",
    )
    env = make_env("conveyor")
    env.reset(seed=0)
    agent = stage.apply(np.array([-0.5, 0.3], np.float32), 0)
    correction = teacher.correct(env, agent, 0, stage.taught(0))
    np.testing.assert_allclose(correction.action, [0.9, -1.0])  # x the teacher's, z held low
    agent = stage.apply(np.array([-0.5, 0.3], np.float32), 1)
    np.testing.assert_allclose(teacher.correct(env, agent, 1, stage.taught(1)).action, [-0.5, 0.9])


def test_summary_reports_each_stage_at_its_end(frozen_carry):
    config = _config()
    summary = summarize(config, {"oracle_return": 1.0, "random_return": 0.0}, [frozen_carry["result"]], 1.0)
    assert [(s["name"], s["steps"], s["start_step"], s["end"]["step"]) for s in summary["stages"]] == [
        ("orange", ORANGE, 0, ORANGE),
        ("pear", PEAR, ORANGE, ORANGE + PEAR),
    ]
    assert set(summary["stages"][0]["end"]) >= {"return_mean", "orange_selection_rate", "pear_rejection_rate"}
    assert json.loads(json.dumps(summary["config"]["curriculum"]))["stages"] == [["orange", ORANGE], ["pear", PEAR]]


def test_runs_without_stages_keep_their_keys_and_configs():
    network = Network(ModelConfig(), 2)
    assert any(k.startswith("policy.layers.") for k in network.state_dict())
    assert not any(k.startswith("policy.heads.") for k in network.state_dict())
    staged = Network(ModelConfig(), 2, ((0,), (1,)))
    layers = {f"layers.{i}.{p}" for i in (0, 1, 3, 5) for p in ("weight", "bias")}
    assert {k for k in network.state_dict() if k.startswith("policy.")} == {f"policy.{k}" for k in layers}
    assert {k for k in staged.state_dict() if k.startswith("policy.")} == {f"policy.heads.{h}.{k}" for h in (0, 1) for k in layers}
    assert "curriculum" not in SimulateConfig(**TINY).to_dict()  # sweep hashes and summary.json as before
    assert "curriculum" not in serve_config(env="conveyor").to_dict()
    torch.manual_seed(0)
    a = Network(ModelConfig(), 1).state_dict()
    torch.manual_seed(0)
    b = Network(ModelConfig(), 1, None).state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize(
    "text, message",
    [
        ("orange", "give each stage's steps"),
        ("orange:10,apple:10", "unknown stage 'apple'"),
        ("orange:10,orange:10", "names a stage twice"),
        ("orange:0", "whole number >= 1"),
        ("orange:10;pear:10", "give each stage's steps"),
    ],
)
def test_bad_stage_values_are_explained(text, message):
    with pytest.raises(StudioError, match=message):
        parse_stages(text, declared_stages(make_env("conveyor")), steps=True)


def test_bad_stage_flags_on_the_command_line(tmp_path, capsys):
    def error(*argv):
        assert main(["simulate", "--out", str(tmp_path / "out"), "--quiet", *argv]) == 2
        return capsys.readouterr().err

    assert "declares no stages" in error("--env", "pendulum", "--stages", "a:10")
    assert "add up to 30, --steps is 40" in error("--env", "conveyor", "--stages", "orange:10,pear:20", "--steps", "40")
    assert "apply with --stages only" in error("--env", "conveyor", "--stage-keep", "learning")
    assert "apply with --stages only" in error("--env", "conveyor", "--stage-head-start", "fresh")
    with pytest.raises(SystemExit):
        main(["simulate", "--out", str(tmp_path / "out"), "--env", "conveyor", "--stages", "orange:10", "--stage-head-start", "middle"])
    assert "invalid choice: 'middle'" in capsys.readouterr().err
    assert "names only" in str(
        pytest.raises(StudioError, parse_stages, "orange:5", declared_stages(make_env("conveyor")), steps=False).value
    )


def test_a_declaration_is_checked():
    with pytest.raises(StudioError, match="both teaches and holds"):
        Stage("a", taught=(0,), held={0: 1.0})
    with pytest.raises(StudioError, match="same action dimension"):
        Curriculum([Stage("a", taught=(0,)), Stage("b", taught=(0,))], 2)


def _wait(predicate, timeout=20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        time.sleep(0.02)
    return predicate()


def test_a_served_session_records_its_stages_and_the_next_stage_button_moves_on(tmp_path):
    config = serve_config(
        env="conveyor", sessions_dir=str(tmp_path), episode_steps=40, curriculum=CurriculumConfig(stages=(("orange", None), ("pear", None)))
    )
    session = TeachingSession(config)
    try:
        assert session.stage_info["name"] == "orange" and not session.env.unwrapped.pears
        session.channel.press(client="t", control="ArrowUp", source="keyboard", h=[0.0, 1.0])  # z: not taught yet
        assert _wait(lambda: session.step >= 10)
        session.channel.release(client="t", control="ArrowUp")
        session.channel.press(client="t", control="ArrowRight", source="keyboard", h=[1.0, 0.0])
        assert _wait(lambda: session.learner.corrections_handled >= 3)
        session.channel.release(client="t", control="ArrowRight")
        assert session.next_stage()
        assert _wait(lambda: session.stage == 1)
        switched = session.step
        # the learner may still be fitting stage 0's last corrections: the x head is frozen from the
        # moment it handles the switch, not from the loop's
        assert _wait(lambda: session.learner.learner.stage == 1)
        x_head = _weights(session.learner.network.policy.heads[0])
        session.channel.press(client="t", control="ArrowUp", source="keyboard", h=[0.0, 1.0])
        assert _wait(lambda: session.step >= switched + 15)
        session.channel.release(client="t", control="ArrowUp")
        assert not session.next_stage()  # the last stage
        time.sleep(0.3)
    finally:
        session.close()
    assert session.env.unwrapped.pears and session.learner.learner.stage == 1
    assert _same(x_head, _weights(session.learner.network.policy.heads[0]))  # frozen
    steps = read_steps(session.folder)
    stage = steps["stage"]
    orange = stage == "orange"
    assert set(stage) == {"orange", "pear"} and orange[: switched - 1].all() and not orange[switched:].any()
    np.testing.assert_array_equal(steps["executed_action"][orange][:, 1], -1.0)  # held on the belt
    assert not steps["h"][orange][:, 1].any() and steps["h"][orange][:, 0].any()  # the up key did nothing
    assert not steps["h"][~orange][:, 0].any() and steps["h"][~orange][:, 1].any()
    meta = json.loads((session.folder / "session.json").read_text())
    assert [(s["name"], s["start_step"]) for s in meta["stages"]][0] == ("orange", 0)
    assert meta["stages"][1]["name"] == "pear" and abs(meta["stages"][1]["start_step"] - switched) <= 1
