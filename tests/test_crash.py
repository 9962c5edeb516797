"""A `kill -9` of `studio serve` mid-session leaves a folder every reader opens, marked crashed,
missing at most the last second of steps."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
import urllib.request

from helpers import free_port, wait_until
from websockets.sync.client import connect

from studio.sessions.catalog import effective_status, list_sessions, read_events, read_metadata
from studio.sessions.folder import count_steps
from studio.sessions.recorder import read_steps


def test_kill_9_leaves_a_readable_crashed_session(tmp_path):
    port = free_port()
    serve = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "studio.cli",
            "serve",
            "--no-browser-ui",
            "--env",
            "pendulum",
            "--episode-steps",
            "30",
            "--api-port",
            str(port),
            "--sessions",
            str(tmp_path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert wait_until(lambda: any(tmp_path.glob("*/steps/*.npz")), 60), "no steps were recorded"
        (folder,) = tmp_path.iterdir()
        assert wait_until(lambda: count_steps(folder) >= 70, 30)  # a few episodes and flushes
        with connect(f"ws://127.0.0.1:{port}/ws/teacher?client=probe", open_timeout=10) as ws:
            assert json.loads(ws.recv(timeout=10))["type"] == "hello"
        time.sleep(0.3)  # its connect and disconnect events are flushed at once
        status = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/api/status", timeout=10).read())
        assert effective_status(read_metadata(folder)) == "running"  # alive: not taken for a crash
        serve.send_signal(signal.SIGKILL)
        serve.wait(timeout=30)
    finally:
        if serve.poll() is None:
            serve.kill()
    metadata = read_metadata(folder)
    assert metadata["status"] == "running" and metadata["pid"] == serve.pid  # nothing closed it ...
    assert effective_status(metadata) == "crashed"  # ... and readers know
    (row,) = list_sessions(tmp_path)
    assert row["status"] == "crashed" and row["steps"] == count_steps(folder)
    steps = read_steps(folder)
    assert steps["step"].tolist() == list(range(1, len(steps["step"]) + 1))  # every step up to the last flush
    assert len(steps["step"]) >= status["step"] - 30  # at most about a second (20 steps) behind what it had done
    with open(folder / "episodes.csv") as f:
        episodes = list(csv.DictReader(f))
    assert len(episodes) >= 2 and all(int(e["length"]) == 30 for e in episodes[:2])
    assert [e["type"] for e in read_events(folder) if e.get("client", "").startswith("teacher:probe")] == ["connect", "disconnect"]
    # the exports read it too, up to its last flushed step; its cut-off last episode is truncated
    from studio.sessions.export import export_csv, export_minari

    export_csv(folder, tmp_path / "csv")
    assert len((tmp_path / "csv" / "steps.csv").read_text().splitlines()) == len(steps["step"]) + 1
    dataset_id, _ = export_minari(folder, tmp_path / "minari")
    import minari

    os.environ["MINARI_DATASETS_PATH"] = str(tmp_path / "minari")
    try:
        dataset = minari.load_dataset(dataset_id)
        assert dataset.total_steps == len(steps["step"]) and list(dataset.iterate_episodes())[-1].truncations[-1]
    finally:
        del os.environ["MINARI_DATASETS_PATH"]
    # the study report reads it too (as a participant's teaching session)
    from studio.study.config import StudyPlan, new_study, write_study
    from studio.study.protocol import Protocol
    from studio.study.report import write_study_report

    study = new_study("crash", StudyPlan(participants=1, conditions="dcoach", time_limit_s=60, practice_s=0, episode_seconds=1.5))
    write_study(tmp_path / "studies", study)
    protocol = Protocol(study, "P01", tmp_path / "studies")
    protocol.answer("consent", {"agree": True})
    protocol.answer("form", {f["id"]: f["options"][0] for f in study.form})
    protocol.answer("instructions:0")
    protocol.start_session(folder.name)
    summary = write_study_report(study, tmp_path / "studies", tmp_path, tmp_path / "report")
    assert summary["conditions"]["dcoach"]["participants"] == 1 and not summary["problems"]
    assert len((tmp_path / "report" / "episodes.csv").read_text().splitlines()) == len(episodes) + 1

    from studio.ui.replay import ReplayApp

    replay = ReplayApp(folder, port=free_port())  # the replay page opens it too
    try:
        replay.show(replay.count - 1)
        assert replay.count == len(steps["step"]) and f"step **{len(steps['step'])}**" in replay.status.content
    finally:
        replay.close()
    listing = subprocess.run(
        [sys.executable, "-m", "studio.cli", "sessions", "--sessions", str(tmp_path)], capture_output=True, text=True, timeout=60
    )
    assert listing.returncode == 0 and "crashed" in listing.stdout and folder.name in listing.stdout


def test_a_truncated_events_line_is_skipped(tmp_path):
    (tmp_path / "events.jsonl").write_text('{"type": "press", "step": 1}\n{"type": "rel')
    assert read_events(tmp_path) == [{"type": "press", "step": 1}]


def test_a_session_of_another_live_process_is_running_and_a_reused_pid_is_not(tmp_path):
    from studio.sessions.folder import process_identity

    me = process_identity()
    assert effective_status({"status": "running", **me}) == "running"
    assert effective_status({"status": "running", **me, "pid_started": -1}) == "crashed"  # the pid was reused
    assert effective_status({"status": "running", **me, "host": "elsewhere"}) == "running"  # cannot tell
    assert effective_status({"status": "complete", **me}) == "complete"
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    assert effective_status({"status": "running", "host": me["host"], "pid": child.pid, "pid_started": None}) == "crashed"
    assert os.getpid() == me["pid"]
