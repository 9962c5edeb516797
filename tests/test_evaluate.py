"""`studio eval`: a saved policy runs alone again, gives its run's last evaluation back, and is filmed."""

import json

import cv2
import pytest

from studio import cli
from studio.core.config import CurriculumConfig, SimulateConfig, WorldModelConfig, serve_config
from studio.runs.simulate import run, write_outputs
from studio.runtime.session import TeachingSession


def _simulate(out, **values):
    config = SimulateConfig(env="mountaincar", steps=150, seeds=(0, 1), eval_every=150, eval_episodes=1, episode_steps=50, **values)
    summary, results = run(config, show_progress=False)
    write_outputs(out, summary, results)
    assert summary["wm_updates_per_step"] > 0  # the world model moved: the saved weights must be the evaluated ones
    return summary, results


def test_eval_of_a_simulate_run_gives_its_last_evaluation_again_and_films_it(tmp_path, capsys):
    _, results = _simulate(tmp_path / "run")
    video = tmp_path / "film.mp4"
    assert cli.main(["eval", str(tmp_path / "run"), "--episodes", "1", "--seed", "1", "--video", str(video)]) == 0
    (row,) = json.loads(capsys.readouterr().out)["policies"]
    assert row["returns"] == results[1]["curve"][-1]["returns"] == row["recorded_returns"]
    capture = cv2.VideoCapture(str(video))
    assert capture.isOpened() and int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 51  # the reset scene, then 50 steps
    ok, frame = capture.read()
    assert ok and frame.shape[2] == 3 and frame.std() > 1  # a picture, not a blank
    capture.release()

    assert cli.main(["eval", str(tmp_path / "run"), "--episodes", "2"]) == 0  # every seed, more episodes
    rows = json.loads(capsys.readouterr().out)["policies"]
    assert [r["returns"][0] for r in rows] == [r["curve"][-1]["returns"][0] for r in results]


def test_eval_of_a_staged_run_acts_as_its_last_stage(tmp_path, capsys):
    """A run that ends in conveyor's orange stage holds z on the belt, on a belt without pears:
    evaluated without the stage, the untrained pear head moves the end effector's height and the
    returns are not the run's (-5 against -4 before the fix)."""
    config = SimulateConfig(
        env="conveyor",
        steps=40,
        seeds=(0,),
        eval_every=40,
        eval_episodes=1,
        episode_steps=300,
        world_model=WorldModelConfig(updates_per_step=0.1, min_transitions=10),
        curriculum=CurriculumConfig(stages=(("orange", 40),)),
    )
    summary, results = run(config, show_progress=False)
    write_outputs(tmp_path / "run", summary, results)
    assert cli.main(["eval", str(tmp_path / "run"), "--episodes", "1"]) == 0
    (row,) = json.loads(capsys.readouterr().out)["policies"]
    last = results[0]["curve"][-1]
    assert row["returns"] == last["returns"] == row["recorded_returns"]
    assert row["orange_selection_rate"] == last["success_rates"]["orange_selection_rate"] > 0
    assert row["pear_rejection_rate"] is None  # the orange stage's belt carries no pears


def test_eval_of_a_session_runs_its_last_checkpoint(tmp_path, capsys):
    session = TeachingSession(serve_config(env="mountaincar", sessions_dir=str(tmp_path), episode_steps=20, hz=100))
    try:
        import time

        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and session.episode < 2:
            time.sleep(0.05)
    finally:
        session.close()
    assert cli.main(["eval", session.id, "--sessions", str(tmp_path), "--episodes", "1"]) == 0
    (row,) = json.loads(capsys.readouterr().out)["policies"]
    assert row["env"] == "mountaincar" and session.id in row["policy"] and len(row["returns"]) == 1


@pytest.mark.parametrize(
    "args, message",
    [
        (["nowhere-1"], "no session"),
        (["{run}", "--seed", "7"], "no saved network for seed 7"),
        (["{run}", "--video", "film.avi"], "must name an .mp4"),
        (["{run}", "--episodes", "0"], "--episodes must be >= 1"),
    ],
)
def test_eval_refuses_bad_input_clearly(tmp_path, capsys, args, message):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "summary.json").write_text("{}")
    args = [a.replace("{run}", str(tmp_path / "run")) for a in args]
    assert cli.main(["eval", *args, "--sessions", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err


def test_a_corrupt_network_file_is_refused(tmp_path, capsys):
    (tmp_path / "run" / "networks").mkdir(parents=True)
    (tmp_path / "run" / "summary.json").write_text("{}")
    (tmp_path / "run" / "networks" / "seed-0.pt").write_bytes(b"not a network")
    assert cli.main(["eval", str(tmp_path / "run")]) == 2
    assert "cannot be read" in capsys.readouterr().err
