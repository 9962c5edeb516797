"""`studio serve --clock lockstep` + `studio teach` as real processes: the policy improves, every
correction is recorded as scripted, the pair agrees with `studio simulate`, and the client
finds a restarted server."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import free_port

from studio.sessions.recorder import read_steps

# seed 0 at the default world-model budget: `studio simulate` measured -0.17 -> 0.26 normalised in 1000 steps
# (seeds 1-3: +0.23, +0.42, +0.34)
RUN = ["--env", "pendulum", "--method", "dcoach", "--steps", "1000", "--eval-every", "500", "--eval-episodes", "2"]
SEED = "0"


def _studio(*args, **kwargs):
    return subprocess.Popen(
        [sys.executable, "-m", "studio.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs
    )


def _finish(process, timeout):
    try:
        out, err = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
        pytest.fail(f"{process.args[3:6]} did not finish in {timeout} s:\n{out[-2000:]}\n{err[-2000:]}")
    return process.returncode, out, err


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    """One lockstep session taught by `studio teach`, and the simulate run with the same settings, side by side."""
    root = tmp_path_factory.mktemp("lockstep")
    port = free_port()
    serve = _studio(
        "serve",
        *RUN,
        "--seed",
        SEED,
        "--clock",
        "lockstep",
        "--allow-scripted-teacher",
        "--api-port",
        str(port),
        "--sessions",
        str(root / "sessions"),
    )
    simulate = _studio("simulate", *RUN, "--seeds", "1", "--first-seed", SEED, "--out", str(root / "simulate"), "--quiet")
    teach = _studio("teach", "--url", f"http://127.0.0.1:{port}", "--oracle", "pendulum", "--quiet")
    try:
        teach_result = _finish(teach, 900)
        serve_result = _finish(serve, 60)
        simulate_result = _finish(simulate, 900)
    finally:
        for process in (serve, simulate, teach):
            if process.poll() is None:
                process.kill()
    assert teach_result[0] == 0, teach_result[2][-3000:]
    assert serve_result[0] == 0, serve_result[2][-3000:]
    assert simulate_result[0] == 0, simulate_result[2][-3000:]
    (folder,) = (root / "sessions").iterdir()
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    summary = json.loads((root / "simulate" / "summary.json").read_text())
    return {"folder": folder, "events": events, "summary": summary, "teach_out": teach_result[1], "serve_out": serve_result[1]}


def test_a_scripted_teacher_in_lockstep_improves_the_policy_and_every_correction_is_recorded(lockstep_run):
    events, folder = lockstep_run["events"], lockstep_run["folder"]
    evaluations = [e for e in events if e["type"] == "evaluation"]
    assert [e["step"] for e in evaluations] == [0, 500, 1000]
    assert evaluations[-1]["normalized"] > evaluations[0]["normalized"] + 0.15, evaluations  # clearly above the untrained
    steps = read_steps(folder)
    assert steps["step"].tolist() == list(range(1, 1001))  # all of them, in order
    corrected = np.any(steps["h"] != 0, axis=1)
    assert corrected.sum() > 300
    assert set(steps["source"][corrected].tolist()) == {"scripted"} and set(steps["source"][~corrected].tolist()) == {""}
    applied = [e for e in events if e["type"] == "applied"]
    assert sorted(e["step"] for e in applied) == steps["step"][corrected].tolist()
    assert all(e["source"] == "scripted" and e["client"].startswith("teacher:teach") for e in applied)
    assert not [e for e in events if e["type"] == "timeout"]
    metadata = json.loads((folder / "session.json").read_text())
    assert metadata["status"] == "complete" and metadata["clock"] == "lockstep"
    assert f"{corrected.sum()} corrections sent" in lockstep_run["teach_out"]
    assert "ran its 1000 steps" in lockstep_run["serve_out"]


def test_serve_and_teach_in_lockstep_agree_with_simulate(lockstep_run):
    finished = next(e for e in lockstep_run["events"] if e["type"] == "finished")
    summary = lockstep_run["summary"]
    evaluations = [e for e in lockstep_run["events"] if e["type"] == "evaluation"]
    feedback = summary["feedback_steps_mean"]
    assert abs(finished["feedback_steps"] - feedback) <= 0.05 * feedback, (finished, feedback)
    assert abs(evaluations[-1]["normalized"] - summary["final_normalized_mean"]) <= 0.1
    # in fact the same run: the same teacher code on the same state and the same random stream
    assert finished["feedback_steps"] == feedback
    assert [e["return_mean"] for e in evaluations] == [p["return_mean"] for p in summary["curve"]]


def test_the_teacher_waits_for_the_server_and_reconnects_after_a_restart(tmp_path):
    port = free_port()
    teach = _studio("teach", "--url", f"http://127.0.0.1:{port}", "--wait-seconds", "120", "--quiet")
    common = [
        "--env",
        "mountaincar",
        "--clock",
        "lockstep",
        "--allow-scripted-teacher",
        "--api-port",
        str(port),
        "--eval-every",
        "100000",
        "--eval-episodes",
        "1",
        "--episode-steps",
        "50",
    ]
    first = second = None
    try:
        time.sleep(2.0)  # the teacher starts first and waits
        first = _studio("serve", *common, "--sessions", str(tmp_path / "a"))
        deadline = time.monotonic() + 120
        steps_file = None
        while time.monotonic() < deadline:  # taught for a while: steps are on disk
            found = list((tmp_path / "a").glob("*/steps/*.npz"))
            if found:
                steps_file = found[0]
                break
            time.sleep(0.2)
        assert steps_file is not None, "the first server was never taught"
        first.send_signal(signal.SIGTERM)
        assert _finish(first, 60)[0] == 0
        assert teach.poll() is None  # the teacher outlives the server and waits for the next one
        second = _studio("serve", *common, "--steps", "60", "--sessions", str(tmp_path / "b"))
        code, out, err = _finish(teach, 300)
        assert code == 0, err[-2000:]
        assert "ended at step 60" in out
        assert _finish(second, 60)[0] == 0
    finally:
        for process in (teach, first, second):
            if process is not None and process.poll() is None:
                process.kill()
    (folder,) = (tmp_path / "b").iterdir()
    assert read_steps(folder)["step"].tolist() == list(range(1, 61))


def test_teach_explains_a_missing_server_and_a_human_session(tmp_path):
    port = free_port()
    code, _, err = _finish(_studio("teach", "--url", f"http://127.0.0.1:{port}", "--wait-seconds", "1", "--quiet"), 60)
    assert code == 2 and "no studio server" in err and "Traceback" not in err
    code, _, err = _finish(_studio("teach", "--url", "ftp://nowhere", "--quiet"), 60)
    assert code == 2 and "--url" in err
    serve = _studio("serve", "--env", "mountaincar", "--no-browser-ui", "--api-port", str(port), "--sessions", str(tmp_path))
    try:
        code, _, err = _finish(_studio("teach", "--url", f"http://127.0.0.1:{port}", "--wait-seconds", "60", "--quiet"), 120)
        assert code == 2 and "--allow-scripted-teacher" in err and "Traceback" not in err
    finally:
        serve.send_signal(signal.SIGTERM)
        _finish(serve, 60)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["serve", "--clock", "sometimes"], "invalid choice"),
        (["serve", "--steps", "10"], "--clock lockstep only"),
        (["serve", "--method", "dagger"], "--clock lockstep"),
        (["serve", "--clock", "lockstep", "--answer-timeout", "0"], "--answer-timeout"),
        (["teach", "--wait-seconds", "0"], "--wait-seconds"),
    ],
)
def test_bad_flags_get_a_clear_message(argv, message, tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "studio.cli", *argv, *(["--sessions", str(tmp_path)] if argv[0] == "serve" else [])],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "STUDIO_TOKEN": ""},
    )
    assert result.returncode == 2 and message in result.stderr and "Traceback" not in result.stderr, result.stderr
