"""`studio serve --resume`: a session killed with -9 continues from its last checkpoint, with its
learner (network, optimisers, buffers), its step count and its curves."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import torch
from helpers import free_port, run_cli, wait_until
from websockets.sync.client import connect

from studio.core.config import serve_config_from_dict
from studio.model import files as checkpoint
from studio.runtime.session import TeachingSession
from studio.sessions.catalog import effective_status, read_episode_rows, read_events, read_metadata
from studio.sessions.folder import read_columns


def _serve(*args):
    return subprocess.Popen(
        [sys.executable, "-m", "studio.cli", "serve", "--no-browser-ui", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def resume_event(folder):
    return next(e for e in read_events(folder) if e["type"] == "resume")


def _answers(port: int) -> bool:
    import urllib.request

    try:
        urllib.request.urlopen(f"http://127.0.0.1:{port}/api/status", timeout=2).read()
        return True
    except OSError:
        return False


def _browser_tab(port: int, client: str):
    """A /ws/browser connection that has read its controls message, ready to press keys."""
    ws = connect(f"ws://127.0.0.1:{port}/ws/browser?client={client}", open_timeout=30)
    ws.recv(timeout=10)
    return ws


def _press(ws, control: str = "ArrowRight") -> None:
    ws.send(json.dumps({"type": "press", "control": control, "source": "keyboard"}))


def test_a_killed_session_resumes_with_its_learner_steps_and_curves(tmp_path):
    port = free_port()
    serve = _serve("--env", "mountaincar", "--episode-steps", "30", "--api-port", str(port), "--sessions", str(tmp_path))
    try:
        assert wait_until(lambda: _answers(port), 60)
        (folder,) = tmp_path.iterdir()
        with _browser_tab(port, "tab-r") as ws:
            _press(ws)
            time.sleep(1.0)
            ws.send(json.dumps({"type": "release", "control": "ArrowRight"}))
        # two training episodes later a checkpoint holds what the corrections taught
        assert wait_until(lambda: len(read_episode_rows(folder)) >= 3 and checkpoint.latest(folder / "checkpoints") is not None, 60)
        time.sleep(1.5)
        serve.send_signal(signal.SIGKILL)
        serve.wait(timeout=30)
    finally:
        if serve.poll() is None:
            serve.kill()
    assert effective_status(read_metadata(folder)) == "crashed"
    saved = checkpoint.load(checkpoint.latest(folder / "checkpoints"))
    assert saved["learner"].updates > 0 and saved["learner"].buffer.total > 5  # the corrections are in it
    recorded = read_columns(folder, ("step",))["step"]
    episodes_before = read_episode_rows(folder)

    config = serve_config_from_dict(read_metadata(folder)["config"])
    session = TeachingSession(config, resume=folder)
    try:
        assert session.step >= recorded.max() and len(session.episodes) >= len(episodes_before)  # it steps already
        learner = session.learner.learner
        assert learner.updates == saved["learner"].updates and learner.buffer.total == saved["learner"].buffer.total
        assert session.learner.trainer.iterations == saved["trainer"].iterations
        assert learner.optimizer.state_dict()["state"].keys() == saved["learner"].optimizer.state_dict()["state"].keys()
        for name, value in saved["network"].state_dict().items():
            torch.testing.assert_close(session.network.state_dict()[name], value)  # the actor starts from it
        assert learner.network is session.learner.network  # one network, as before the crash
        started = session.step
        assert wait_until(lambda: session.step >= started + 32, 30)  # a whole new 30-step episode
    finally:
        session.close()
    steps = read_columns(folder, ("step",))["step"]
    lost = set(range(1, int(steps.max()) + 1)) - set(steps.tolist())
    assert len(steps) == len(set(steps.tolist())) and np.all(np.diff(steps) > 0)  # no step twice, in order
    resumed_at = resume_event(folder)["step"]
    assert lost == set(range(int(recorded.max()) + 1, resumed_at + 1)) and len(lost) <= 30  # only the crash's last second
    metadata = read_metadata(folder)
    assert metadata["status"] == "complete" and metadata["resumed"][0]["previous_status"] == "running"
    resume = resume_event(folder)
    assert resume["checkpoint"] and resume["step"] == max(recorded.max(), episodes_before[-1]["first_step"] + 29)
    rows = read_episode_rows(folder)
    assert rows[: len(episodes_before)] == episodes_before
    assert rows[len(episodes_before)]["first_step"] == resume["step"] + 1
    assert rows[len(episodes_before)]["episode"] == resume["episode"] + 1


def test_the_cli_resumes_and_refuses_what_it_cannot(tmp_path):
    port = free_port()
    first = _serve("--env", "pendulum", "--episode-steps", "20", "--api-port", str(port), "--sessions", str(tmp_path))
    try:
        assert wait_until(lambda: any(tmp_path.glob("*/steps/*.npz")), 60)
        (folder,) = tmp_path.iterdir()
        refused = run_cli("serve", "--resume", folder.name, "--sessions", tmp_path, "--no-browser-ui", "--api-port", free_port())
        assert refused.returncode == 2 and "still running" in refused.stderr
    finally:
        first.send_signal(signal.SIGTERM)
        first.wait(timeout=60)
    assert read_metadata(folder)["status"] == "complete"
    for extra, complaint in ((["--env", "mountaincar"], "drop --env"), ([], None)):
        args = ["--resume", folder.name, "--sessions", str(tmp_path), "--api-port", str(free_port()), *extra]
        if complaint:
            result = run_cli("serve", "--no-browser-ui", *args)
            assert result.returncode == 2 and complaint in result.stderr and "Traceback" not in result.stderr
            continue
        last = int(read_columns(folder, ("step",))["step"].max())  # before the resumed server records more
        second = _serve(*args)
        try:
            line = second.stdout.readline()
            assert "continuing" in line and f"after step {last}" in line
            time.sleep(1.0)
        finally:
            second.send_signal(signal.SIGTERM)
            assert second.wait(timeout=60) == 0
    assert read_metadata(folder)["status"] == "complete" and len(read_metadata(folder)["resumed"]) == 1
    bad = run_cli("serve", "--resume", "../x", "--sessions", tmp_path)
    assert bad.returncode == 2 and "bad session id" in bad.stderr
    assert np.all(np.diff(read_columns(folder, ("step",))["step"]) == 1)


def test_sigterm_while_correcting_records_every_step_and_the_learner_has_them_all(tmp_path):
    """A key held up to the moment of SIGTERM: the server ends cleanly, the recording has every
    step in order, and the final checkpoint's learner took in every training step recorded."""
    port = free_port()
    serve = _serve("--env", "pendulum", "--api-port", str(port), "--sessions", str(tmp_path))
    try:
        assert wait_until(lambda: _answers(port), 60)
        (folder,) = tmp_path.iterdir()
        with _browser_tab(port, "tab-t") as ws:
            _press(ws)
            assert wait_until(lambda: len(read_columns(folder, ("step",))["step"]) > 60, 60)
            serve.send_signal(signal.SIGTERM)  # the key still held
            assert serve.wait(timeout=120) == 0
    finally:
        if serve.poll() is None:
            serve.kill()
    assert read_metadata(folder)["status"] == "complete"
    recorded = read_columns(folder, ("step", "eval", "h"))
    assert recorded["step"].tolist() == list(range(1, len(recorded["step"]) + 1))
    corrected = np.any(recorded["h"] != 0, axis=1)
    assert corrected.sum() > 30
    saved = checkpoint.load(checkpoint.latest(folder / "checkpoints"))
    assert saved["handled_step"] == int(recorded["step"][~recorded["eval"].astype(bool)].max())
    assert saved["learner"].buffer.total == int(corrected.sum())  # every correction reached the learner
