"""The learner's time split: one rule for serve (measured time) and simulate (the cost table)."""

import dataclasses

import numpy as np
import pytest
import torch
from helpers import filled_history, wait_until

from studio.core.config import DCoachConfig, ImitationConfig, ModelConfig, WorldModelConfig
from studio.learners import PolicyStep, make_learner
from studio.learners.schedule import POLICY, WORLD_MODEL, LearnerCosts, TimeSplit
from studio.model import Network
from studio.runtime.learner_thread import EpisodeStart, LearnerThread, StepMessage
from studio.runtime.seed_run import LearnerBudget


def test_replays_stop_once_the_policy_has_its_share_and_resume_as_it_decays():
    split = TimeSplit(policy_share=0.25, horizon=10.0)
    split.charge(WORLD_MODEL, 3.0, now=1.0)
    split.charge(POLICY, 1.0, now=1.0)
    assert split.may_replay()  # exactly a quarter
    split.charge(POLICY, 0.5, now=1.0)
    assert not split.may_replay()
    split.charge(WORLD_MODEL, 2.0, now=5.0)  # the world model's time since then restores the share
    assert split.may_replay()


def test_replays_wait_while_the_world_model_is_below_its_floor():
    split = TimeSplit(policy_share=0.6, horizon=10.0, wm_floor=0.3)
    split.charge(WORLD_MODEL, 3.0, now=1.0)
    split.charge(POLICY, 1.0, now=1.0)
    assert split.may_replay() and split.wm_rate() is None  # no step counted yet: no floor
    split.count(1.0, steps=100, iterations=20)
    assert split.wm_rate() == pytest.approx(0.2) and not split.may_replay()  # the share allows it, the floor not
    split.count(5.0, steps=20, iterations=30)  # the world model catches up
    assert split.wm_rate() > 0.3 and split.may_replay()
    assert TimeSplit(policy_share=0.6, wm_floor=0.0).may_replay()
    with pytest.raises(ValueError, match="wm_floor"):
        TimeSplit(policy_share=0.6, wm_floor=-1.0)


def test_simulate_keeps_the_world_model_at_its_floor_when_the_learner_is_starved():
    """A learner with little time per step: without a floor the replays take their share and the world
    model falls far below the floor; with it the replays give way and the world model keeps the floor."""
    costs = LearnerCosts(ms_per_step=15.0, wm_iteration_ms=30.0, policy_update_ms=10.0, feature_ms=1.0, step_ms=0.5)
    rates, dropped = {}, {}
    for floor in (0.0, 0.3):
        learner = _dcoach()
        budget = LearnerBudget(costs, WorldModelConfig(wm_floor=floor), learner, enabled=True)
        total = 0
        for chunk in range(100):
            iterations = budget.chunk(10, now=chunk * 0.5)
            total += iterations if chunk >= 50 else 0
            _corrections(learner, 10, every=10)
        rates[floor], dropped[floor] = total / 500, learner.replays_dropped
    assert rates[0.0] < 0.25 and dropped[0.0] < dropped[0.3], (rates, dropped)
    assert rates[0.3] >= 0.28, rates


def _dcoach(feature_refresh=20):
    torch.manual_seed(0)
    net = Network(ModelConfig(), action_dim=2)
    return make_learner(
        "dcoach",
        network=net,
        dcoach=DCoachConfig(replay_start=1, replay_every=1),
        imitation=ImitationConfig(),
        history=4,
        rng=np.random.default_rng(0),
        feature_refresh=feature_refresh,
    )


def _corrections(learner, count, every=1):
    frames, actions, valid = filled_history().snapshot()
    for step in range(1, count + 1):
        h = np.ones(2, np.float32) if step % every == 0 else np.zeros(2, np.float32)
        learner.update(PolicyStep(frames, actions, valid, np.zeros(2, np.float32), h, step))


def test_simulate_charges_policy_updates_so_more_corrections_mean_less_world_model():
    costs = LearnerCosts(ms_per_step=40.0, wm_iteration_ms=50.0, policy_update_ms=4.0, feature_ms=1.0)
    iterations = {}
    for every in (1, 10):  # a correction every step, or every tenth
        learner = _dcoach()
        budget = LearnerBudget(costs, WorldModelConfig(), learner, enabled=True)
        total = 0
        for chunk in range(20):
            total += budget.chunk(10, now=chunk * 0.5)
            _corrections(learner, 10, every=every)
        iterations[every] = total
    assert iterations[10] > iterations[1] > 0
    assert iterations[10] <= 20 * 10 * 40.0 / 50.0  # never more than the whole budget buys


def test_a_longer_tau_buys_fewer_world_model_iterations_at_the_calibrated_tau_costs():
    costs = LearnerCosts()
    assert costs.wm_ms("last", costs.calibrated_tau) == costs.wm_ms("last") == costs.wm_iteration_ms
    assert costs.row_ms(costs.calibrated_tau) == costs.feature_ms
    assert costs.wm_ms("last", 40) > 1.5 * costs.wm_iteration_ms and costs.row_ms(40) > 3 * costs.feature_ms
    iterations = {}
    for tau in (10, 40):
        budget = LearnerBudget(costs, WorldModelConfig(sequence_length=tau), _dcoach(), enabled=True)
        iterations[tau] = sum(budget.chunk(10, now=float(k)) for k in range(50))
    assert 0 < iterations[40] < iterations[10] / 1.5
    mless = make_learner(
        "dcoach",
        network=Network(ModelConfig(arch="mless"), action_dim=2),
        dcoach=DCoachConfig(),
        imitation=ImitationConfig(),
        history=40,
        rng=np.random.default_rng(0),
    )
    budget = LearnerBudget(costs, WorldModelConfig(sequence_length=40), mless, enabled=True)
    assert sum(budget.chunk(10, now=float(k)) for k in range(50)) == iterations[10]  # M-less encodes one frame either way


def test_a_fixed_rate_ignores_the_policys_cost():
    learner = _dcoach()
    budget = LearnerBudget(LearnerCosts(), WorldModelConfig(updates_per_step=0.25), learner, enabled=True)
    got = []
    for _ in range(4):
        got.append(budget.chunk(10, now=0.0))
        _corrections(learner, 10)
    assert got == [2, 3, 2, 3] and learner.replays_dropped == 0


def test_the_serve_learner_drains_a_backlog_without_replays_at_stop():
    torch.manual_seed(0)
    net = Network(ModelConfig(), action_dim=1)
    thread = LearnerThread(
        network=net,
        method="dcoach",
        world_model=WorldModelConfig(min_transitions=10_000),
        dcoach=DCoachConfig(replay_start=1, replay_every=1),
        imitation=ImitationConfig(),
        seed=0,
    )
    published = []
    thread.on_publish = lambda version, step, wall: published.append(step)
    history = filled_history(length=10, action_dim=1)
    frames, actions, valid = history.snapshot()
    thread.inbox.put(EpisodeStart(np.zeros((64, 64), np.float32)))
    steps = 200
    for step in range(1, steps + 1):  # a correction on every step, all queued before the thread starts
        policy_step = PolicyStep(frames, actions, valid, np.zeros(1, np.float32), np.ones(1, np.float32), step)
        thread.inbox.put(StepMessage(policy_step, np.zeros(1, np.float32), np.zeros((64, 64), np.float32)))
    thread.sent_step = steps
    thread.start()
    thread.stop()
    learner = thread.learner
    assert thread.handled_step == steps and learner.buffer.total == steps  # nothing lost
    assert learner.updates >= steps  # every correction's own update ran
    assert learner.replays_dropped > 0  # behind the loop and then draining: replays waited
    assert published and published[-1] == steps  # the last weights include the last correction
    stats = thread.stats()
    assert stats["backlog_steps"] == 0 and stats["policy_updates"] == learner.updates
    assert stats["seconds"]["policy"] > 0


def test_the_serve_learner_declines_replays_while_its_world_model_is_below_the_floor():
    """A floor no world model can reach: once the world model can train, every replay waits (the
    corrections' own updates still run); without a floor none does."""
    dropped = {}
    for floor in (0.0, 1000.0):
        torch.manual_seed(0)
        net = Network(ModelConfig(), action_dim=1)
        thread = LearnerThread(
            network=net,
            method="dcoach",
            world_model=WorldModelConfig(min_transitions=12, batch_sequences=2, policy_share=1.0, wm_floor=floor),
            dcoach=DCoachConfig(replay_start=1, replay_every=1),
            imitation=ImitationConfig(),
            seed=0,
        )
        frames, actions, valid = filled_history(length=10, action_dim=1).snapshot()
        thread.inbox.put(EpisodeStart(np.zeros((64, 64), np.float32)))
        thread.start()
        steps = 30
        for step in range(1, steps + 1):  # one at a time, as the loop sends them: no backlog
            policy_step = PolicyStep(frames, actions, valid, np.zeros(1, np.float32), np.ones(1, np.float32), step)
            thread.sent_step = step
            thread.inbox.put(StepMessage(policy_step, np.zeros(1, np.float32), np.zeros((64, 64), np.float32)))
            assert wait_until(lambda: thread.handled_step == step, 20)
        assert wait_until(lambda: thread.trainer.iterations >= 1, 20)
        stats = thread.stats()
        thread.stop()
        assert thread.learner.updates >= steps  # every correction's own update ran
        dropped[floor] = stats["dropped_replays"]
        assert stats["recent_wm_rate"] is not None  # steps counted once the world model could train
    assert dropped[0.0] == 0 and dropped[1000.0] >= 30 - 12, dropped


def test_a_learner_checkpoint_round_trips_without_its_scheduler(tmp_path):
    from studio.model import files as checkpoint

    learner = _dcoach()
    learner.may_replay = lambda: False
    _corrections(learner, 3)
    checkpoint.save(tmp_path, {"learner": learner})
    loaded = checkpoint.load(checkpoint.latest(tmp_path))["learner"]
    assert loaded.may_replay() and loaded.buffer.total == 3
    np.testing.assert_array_equal(loaded.buffer.features_at[:3], learner.buffer.features_at[:3])
    assert dataclasses.is_dataclass(LearnerCosts)


def test_the_papers_twenty_sequences_of_one_prediction_cost_more_than_the_default_ten_of_two():
    """As many predictions either way; the paper's design encodes 200 frames, the default 110."""
    costs = LearnerCosts()
    assert costs.wm_ms("last", 10, batch=20, targets=1) > 1.2 * costs.wm_ms("last", 10)
    iterations = {}
    for batch, targets in ((10, 2), (20, 1)):
        config = WorldModelConfig(batch_sequences=batch, targets_per_sequence=targets)
        budget = LearnerBudget(costs, config, _dcoach(), enabled=True)
        iterations[batch] = sum(budget.chunk(10, now=float(k)) for k in range(50))
    assert 0 < iterations[20] < iterations[10] / 1.2


def test_the_measured_costs_arithmetic_gives_the_built_in_table_back_from_its_own_measurement():
    """LearnerCosts.measured (benchmarks/realtime.py --write-costs) does the arithmetic the built-in table
    was made with: session 13's realtime.py figures give the table back."""
    measured = LearnerCosts.measured(
        period_ms=50.0,
        shares={"world_model": 0.541, "policy": 0.407, "publish": 0.048, "idle": 0.0},
        wm_per_step=0.616,
        updates_per_step=1.450,
        rows_per_step=2.948,
    )
    for name, value in LearnerCosts().to_dict().items():
        # the update has since become PolicyHead.sgd_step: 0.51 of autograd's time (benchmarks/policy_update.py)
        assert abs(getattr(measured, name) * (0.51 if name == "policy_update_ms" else 1.0) - value) < 0.05, name
    # a machine half as fast in the learner: each cost doubles and the policy's measured time is kept
    slow = LearnerCosts.measured(
        period_ms=50.0,
        shares={"world_model": 0.4, "policy": 0.55, "publish": 0.05, "idle": 0.0},
        wm_per_step=0.2,
        updates_per_step=1.4,
        rows_per_step=3.0,
    )
    assert slow.wm_iteration_ms == pytest.approx(100.0)
    assert slow.policy_ms(1.4, 3.0) == pytest.approx(0.55 * 50.0)
    # with the updates and rows timed, the step records get the rest of the policy's time
    timed = LearnerCosts.measured(
        period_ms=50.0,
        shares={"world_model": 0.6, "policy": 0.35, "publish": 0.05, "idle": 0.0},
        wm_per_step=0.6,
        updates_per_step=1.5,
        rows_per_step=1.0,
        update_ms=4.0,
        row_ms=1.5,
    )
    assert (timed.policy_update_ms, timed.feature_ms, timed.step_ms) == pytest.approx((4.0, 1.5, 17.5 - 6.0 - 1.5))
    assert timed.policy_ms(1.5, 1.0) == pytest.approx(0.35 * 50.0)
    with pytest.raises(ValueError, match="more than the policy"):
        LearnerCosts.measured(
            period_ms=50.0,
            shares={"world_model": 0.6, "policy": 0.1, "publish": 0.0, "idle": 0.0},
            wm_per_step=0.6,
            updates_per_step=1.5,
            rows_per_step=1.0,
            update_ms=4.0,
            row_ms=1.5,
        )


def test_a_slower_machines_costs_buy_fewer_world_model_iterations_and_bad_files_are_refused(tmp_path):
    import json

    from studio.commands.common import read_learner_costs
    from studio.core.errors import StudioError

    default = LearnerCosts()
    path = tmp_path / "costs.json"
    # a machine half as fast: the learner still gets its share of each step, and everything costs twice as much
    slower = {k: (v if k == "ms_per_step" else 2 * v) for k, v in default.to_dict().items()}
    path.write_text(json.dumps({**slower, "measured": {"machine": "slow"}}))
    slow = read_learner_costs(path)
    assert slow.wm_iteration_ms == 2 * default.wm_iteration_ms and read_learner_costs(None) == default
    iterations = {}
    for name, costs in (("default", default), ("slow", slow)):
        learner = _dcoach()
        budget = LearnerBudget(costs, WorldModelConfig(), learner, enabled=True)
        iterations[name] = 0
        for chunk in range(30):
            iterations[name] += budget.chunk(10, now=chunk * 0.5)
            _corrections(learner, 10, every=4)
    assert 0 < iterations["slow"] < 0.7 * iterations["default"], iterations
    for text, complaint in (
        ("{not json", "not JSON"),
        ("[1, 2]", "JSON object"),
        (json.dumps({"ms_per_step": 40}), "lack wm_iteration_ms"),
        (json.dumps({**default.to_dict(), "feature_ms": -1}), "feature_ms must be a number > 0"),
        (json.dumps({**default.to_dict(), "step_ms": "fast"}), "step_ms must be a number > 0"),
    ):
        path.write_text(text)
        with pytest.raises(StudioError, match=complaint):
            read_learner_costs(path)
    with pytest.raises(StudioError, match="cannot be read"):
        read_learner_costs(tmp_path / "missing.json")
