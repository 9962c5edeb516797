"""A world model that does not start from nothing: `studio pretrain`, ``--world-model PATH`` from
each of its three sources, what is loaded (the world model) and what is not (the policy), the
refusals, and the record of it in summary.json and session.json."""

import dataclasses
import hashlib
import json
import subprocess
import sys
import time

import pytest
import torch

from studio import cli
from studio.core.config import ModelConfig, SimulateConfig, serve_config
from studio.core.errors import StudioError
from studio.envs import make_env
from studio.model import Network, files
from studio.model.files import NETWORK_FORMAT, save_network, world_model_names
from studio.runs.pretrain import PretrainConfig, held_out_quality, pretrain
from studio.runtime.seed_run import SeedRun
from studio.runtime.world_model_io import NOT_WORLD_MODEL, load_world_model

EPISODE = 30
# the paper's network (its decoder outputs the frame: an untrained one is far off, so a tiny budget shows)
MODEL = ModelConfig(wm_target="frame")
# what the CLI call below asks for: 130 steps, training from the 100th transition on
TINY = PretrainConfig(steps=130, episode_steps=EPISODE, eval_episodes=1, model=MODEL)
TINY_ARGS = [
    "--steps",
    "130",
    "--episode-steps",
    str(EPISODE),
    "--eval-episodes",
    "1",
    "--wm-updates-per-step",
    "1",
    "--wm-target",
    "frame",
]
SIMULATE_ARGS = [
    "--steps",
    "20",
    "--seeds",
    "1",
    "--eval-every",
    "20",
    "--eval-episodes",
    "1",
    "--episode-steps",
    "20",
    "--wm-target",
    "frame",
    "--quiet",
]


def _sha256(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _fresh(seed: int = 0, model: ModelConfig = MODEL, action_dim: int = 1) -> Network:
    torch.manual_seed(seed)
    return Network(model, action_dim)


def _world_model(network: Network) -> dict:
    params = dict(network.named_parameters())
    return {name: params[name].detach().clone() for name in world_model_names(network)}


def _policy(network: Network) -> dict:
    return {name: p.detach().clone() for name, p in network.policy.named_parameters()}


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    """A `studio pretrain` file from the CLI, with a tiny budget (its one subprocess smoke test)."""
    path = tmp_path_factory.mktemp("pretrain") / "pendulum.pt"
    result = subprocess.run(
        [sys.executable, "-m", "studio.cli", "pretrain", *TINY_ARGS, "--out", str(path), "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "held-out next-frame MSE" in result.stdout and f"wrote {path}" in result.stdout
    return path


def test_pretrain_writes_a_world_model_that_predicts_held_out_frames_better_than_an_untrained_one(pretrained):
    saved = torch.load(pretrained, map_location="cpu", weights_only=True)
    assert saved["format"] == "studio-world-model-1" and saved["env"] == "pendulum" and saved["steps"] == 130
    assert saved["wm_updates"] > 0 and not any(name.startswith("policy.") for name in saved["state_dict"])
    # measured again here, on the same held-out frames: the file's world model against an untrained network's
    env = make_env("pendulum", episode_steps=EPISODE)
    trained = _fresh(seed=5)
    load_world_model(pretrained).apply(trained, env="pendulum")
    after = held_out_quality(trained, env, TINY)["wm_eval_loss"]
    before = held_out_quality(_fresh(seed=5), env, TINY)["wm_eval_loss"]
    env.close()
    assert after == pytest.approx(saved["quality"]["wm_eval_loss"], rel=1e-6)
    assert after < 0.75 * before
    assert saved["quality"]["untrained_wm_eval_loss"] > saved["quality"]["wm_eval_loss"]


def test_pretrain_with_the_same_seed_gives_the_same_world_model(pretrained):
    again = pretrain(TINY, show_progress=False)  # in-process, as the CLI's file was made in a subprocess
    saved = torch.load(pretrained, map_location="cpu", weights_only=True)
    assert _same(again["state_dict"], saved["state_dict"]) and again["quality"] == saved["quality"]


def test_loading_takes_the_world_model_and_leaves_the_policy_as_the_seed_made_it(pretrained):
    init = load_world_model(pretrained)
    assert init.kind == "pretrained" and init.sha256 == _sha256(pretrained)
    network, untouched = _fresh(seed=3), _fresh(seed=3)
    init.apply(network, env="pendulum")
    assert _same(_world_model(network), {k: init.state_dict[k] for k in world_model_names(network)})
    assert not _same(_world_model(network), _world_model(untouched))
    assert _same(_policy(network), _policy(untouched))


def test_a_simulate_runs_network_gives_its_world_model_but_not_its_policy(tmp_path):
    trained = _fresh(seed=7)
    path = tmp_path / "run" / "networks" / "seed-7.pt"
    config = SimulateConfig(steps=10, seeds=(7,), model=MODEL).to_dict()
    save_network(path, {"state_dict": trained.state_dict(), "action_dim": 1}, config, seed=7, last_returns=[0.0])
    init = load_world_model(path)
    assert init.kind == "simulate-network" and torch.load(path, weights_only=True)["format"] == NETWORK_FORMAT
    network = _fresh(seed=0)
    init.apply(network, env="pendulum")
    assert _same(_world_model(network), _world_model(trained))
    assert _same(_policy(network), _policy(_fresh(seed=0))) and not _same(_policy(network), _policy(trained))
    with pytest.raises(StudioError, match="give one seed's network"):
        (tmp_path / "run" / "summary.json").write_text("{}")
        load_world_model(tmp_path / "run")


def test_a_session_starts_from_another_sessions_checkpoint_and_says_so(tmp_path):
    from studio.runtime.session import TeachingSession

    config = serve_config(env="mountaincar", sessions_dir=str(tmp_path), episode_steps=20, hz=100)
    first = TeachingSession(config)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and first.episode < 2:
            time.sleep(0.05)
    finally:
        first.close()
    assert json.loads((first.folder / "session.json").read_text())["world_model_init"] is None
    generation = files.latest(first.folder / "checkpoints")
    saved = files.load(generation)["network"]
    by_session, by_generation = load_world_model(first.folder), load_world_model(generation)
    assert by_session.record() == by_generation.record()
    assert by_session.kind == "session-checkpoint" and by_session.env == "mountaincar"
    assert by_session.sha256 == _sha256(generation / "state.pkl")

    second = TeachingSession(config, start_running=False, world_model_init=by_session)
    try:
        assert _same(_world_model(second.network), _world_model(saved))
        assert _same(_world_model(second.learner.network), _world_model(saved))  # the learner thread's copy too
        assert _same(_policy(second.network), _policy(_fresh(seed=0, action_dim=1)))
    finally:
        second.close()
    assert json.loads((second.folder / "session.json").read_text())["world_model_init"] == {
        "path": str(generation / "state.pkl"),
        "sha256": by_session.sha256,
        "kind": "session-checkpoint",
    }


@pytest.mark.parametrize(
    "run, field",
    [
        (dict(env="mountaincar"), "env"),
        (dict(model=dataclasses.replace(MODEL, lstm_actions=False)), "lstm_actions"),
        (dict(model=dataclasses.replace(MODEL, lstm_units=64)), "lstm_units"),
        (dict(model=dataclasses.replace(MODEL, arch="mless")), "arch"),
        (dict(model=dataclasses.replace(MODEL, wm_target="delta")), "wm_target"),  # a later field, compared as it is
        (dict(action_dim=2), "action_dim"),
    ],
)
def test_a_mismatched_architecture_is_refused_naming_the_field(pretrained, run, field):
    init = load_world_model(pretrained)
    run = {"env": "pendulum", "model": MODEL, "action_dim": 1, **run}
    with pytest.raises(StudioError, match=rf"does not fit this run \(.*{field}: the file's"):
        init.check(**run)
    if run["env"] == "pendulum":  # the network itself is refused, and left as it was
        network = _fresh(seed=1, model=run["model"], action_dim=run["action_dim"])
        before = {k: v.clone() for k, v in network.state_dict().items()}
        with pytest.raises(StudioError, match=field):
            init.apply(network, env="pendulum")
        assert _same(network.state_dict(), before)


def test_settings_that_leave_the_world_model_alone_are_not_compared(pretrained):
    assert set(NOT_WORLD_MODEL) == {"policy_units", "actor_memory", "precision"}
    other = dataclasses.replace(MODEL, policy_units=64, actor_memory="window", precision="fp32")
    load_world_model(pretrained).apply(_fresh(model=other), env="pendulum")


def test_the_cli_refuses_a_mismatch_before_anything_starts(pretrained, tmp_path, capsys):
    out = tmp_path / "run"
    assert cli.main(["simulate", *SIMULATE_ARGS, "--world-model", str(pretrained), "--lstm-actions", "off", "--out", str(out)]) == 2
    assert "lstm_actions: the file's True, this run's False" in capsys.readouterr().err
    assert not out.exists()
    assert cli.main(["serve", "--world-model", str(pretrained), "--resume", "some-session"]) == 2
    assert "drop --world-model" in capsys.readouterr().err


def test_missing_and_corrupt_files_are_refused_clearly(pretrained, tmp_path, capsys):
    garbage, truncated, foreign = tmp_path / "garbage.pt", tmp_path / "truncated.pt", tmp_path / "foreign.pt"
    garbage.write_bytes(b"not a world model")
    truncated.write_bytes(pretrained.read_bytes()[:50_000])
    torch.save({"format": "something-else", "state_dict": {}}, foreign)
    partial = tmp_path / "session" / "checkpoints" / "gen-000001"
    partial.mkdir(parents=True)
    (partial / "state.pkl").write_bytes(b"half")
    cases = [
        (garbage, "cannot be read"),
        (truncated, "cannot be read"),
        (foreign, "neither a `studio pretrain` file"),
        (tmp_path / "nowhere.pt", "no such file"),
        (partial, "incomplete"),
        (partial.parents[1], "no complete checkpoint"),
        (tmp_path, "neither a session folder"),
    ]
    for path, message in cases:
        with pytest.raises(StudioError, match=message):
            load_world_model(path)
    out = tmp_path / "run"
    assert cli.main(["simulate", "--world-model", str(garbage), "--out", str(out), "--quiet"]) == 2
    assert "cannot be read" in capsys.readouterr().err and not out.exists()


def test_a_simulate_run_starts_from_the_file_and_records_it(pretrained, tmp_path):
    tiny = SIMULATE_ARGS
    assert cli.main(["simulate", *tiny, "--world-model", str(pretrained), "--out", str(tmp_path / "warm")]) == 0
    summary = json.loads((tmp_path / "warm" / "summary.json").read_text())
    assert summary["world_model_init"] == {"path": str(pretrained), "sha256": _sha256(pretrained), "kind": "pretrained"}
    assert [p["feedback_steps_mean"] for p in summary["curve"]][0] == 0 and summary["curve"][-1]["feedback_steps_mean"] >= 0
    # its own network now loads as a world model too (a simulate run's, kind b)
    assert load_world_model(tmp_path / "warm" / "networks" / "seed-0.pt").kind == "simulate-network"

    init = load_world_model(pretrained)
    run = SeedRun(SimulateConfig(steps=20, seeds=(0,), eval_episodes=1, episode_steps=20, model=MODEL), 0, init)
    try:  # the acting network and the world-model thread's copy both start from the file
        for network in (run.network, run.world_model.shadow):
            assert _same(_world_model(network), {k: init.state_dict[k] for k in world_model_names(network)})
        assert _same(_policy(run.network), _policy(_fresh(seed=0)))
    finally:
        run.close()
    assert cli.main(["simulate", *tiny, "--out", str(tmp_path / "cold")]) == 0
    assert json.loads((tmp_path / "cold" / "summary.json").read_text())["world_model_init"] is None


def test_the_warm_start_benchmark_plans_pretrain_then_cold_and_warm_runs():
    result = subprocess.run(
        [sys.executable, "benchmarks/diagnostics/warm_start.py", "--dry-run", "--seeds", "2", "--steps", "100"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=__import__("pathlib").Path(__file__).parents[1],
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert [line.split(":")[0] for line in lines] == ["pendulum pretrain", "pendulum cold", "pendulum warm"]
    assert all("nice -n 19" in line and "--seeds 2" in line for line in lines[1:])
    assert "--world-model" in lines[2] and "--world-model" not in lines[1]
