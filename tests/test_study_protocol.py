"""A participant's way through a study (kept on disk, resumed after a crash) and the study report
built from real session folders."""

import csv
import itertools
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from studio.core.errors import StudioError
from studio.sessions.recorder import Recorder
from studio.study.config import StudyPlan, new_study, write_study
from studio.study.protocol import Protocol, phases
from studio.study.report import episode_success, write_study_report

FORM = {"age_range": "25-34", "handedness": "right", "video_games": "some", "robots": "none", "machine_learning": "a little"}
TLX = {"mental": 60, "physical": 10, "temporal": 45, "performance": 30, "effort": 55, "frustration": 20}


def _study(tmp_path, participants=2):
    study = new_study("pilot", StudyPlan(participants=participants, time_limit_s=60, practice_s=10, episode_seconds=5))
    write_study(tmp_path / "studies", study)
    return study


def test_the_phases_follow_the_participants_order(tmp_path):
    study = _study(tmp_path)
    assert phases(study, "P02") == [
        "consent",
        "form",
        "instructions:0",
        "practice:0",
        "teach:0",
        "tlx:0",
        "instructions:1",
        "practice:1",
        "teach:1",
        "tlx:1",
        "preference",
        "done",
    ]
    protocol = Protocol(study, "P02", tmp_path / "studies")
    protocol.answer("consent", {"agree": True})
    protocol.answer("form", FORM)
    assert protocol.kind == "instructions" and protocol.method == "hg_dagger"  # P02 starts with B


def test_answers_are_checked_and_a_reload_resumes_at_the_same_step(tmp_path):
    study = _study(tmp_path)
    studies = tmp_path / "studies"
    protocol = Protocol(study, "P01", studies)
    for phase, payload, complaint in (
        ("form", FORM, "is at 'consent'"),
        ("consent", {"agree": False}, "must agree"),
        ("consent", {"agree": "yes"}, "must agree"),
    ):
        with pytest.raises(StudioError, match=complaint):
            protocol.answer(phase, payload)
    protocol.answer("consent", {"agree": True})
    for payload, complaint in (
        ({**FORM, "age_range": "12"}, "Age range"),
        ({**FORM, "name": "Ann"}, "unknown field"),
        ({k: v for k, v in FORM.items() if k != "robots"}, "robots"),
    ):
        with pytest.raises(StudioError, match=complaint):
            protocol.answer("form", payload)
    protocol.answer("form", FORM)
    protocol.answer("instructions:0")
    protocol.start_session("20261213-000000-pendulum-dcoach-aaaa")
    with pytest.raises(StudioError, match="ends when its session does"):
        protocol.answer("practice:0")

    again = Protocol(study, "P01", studies)  # the process crashed and started again
    assert again.phase == "practice:0" and again.session_id() == "20261213-000000-pendulum-dcoach-aaaa"
    again.finish_session()
    again.start_session("20261213-000100-pendulum-dcoach-bbbb")
    again.finish_session()
    for payload, complaint in (
        ({**TLX, "mental": 62}, "steps of 5"),
        ({**TLX, "effort": 120}, "0-100"),
        ({**TLX, "frustration": math.nan}, "0-100"),
        ({k: TLX[k] for k in list(TLX)[:5]}, "frustration"),
    ):
        with pytest.raises(StudioError, match=complaint):
            again.answer("tlx:0", payload)
    again.answer("tlx:0", TLX)
    saved = json.loads(again.path.read_text())
    assert saved["conditions"][0]["tlx"] == TLX and saved["form"] == FORM and saved["consent"]["version"] == "1.0"
    assert again.path.name == "P01.json" and "Ann" not in again.path.read_text()


def test_a_damaged_progress_file_gets_a_clear_message(tmp_path):
    study = _study(tmp_path)
    protocol = Protocol(study, "P01", tmp_path / "studies")
    protocol.answer("consent", {"agree": True})
    protocol.path.write_text("{ broken")
    with pytest.raises(StudioError, match="cannot be read"):
        Protocol(study, "P01", tmp_path / "studies")
    with pytest.raises(StudioError, match="not in study"):
        Protocol(study, "P07", tmp_path / "studies")


_NUMBERS = itertools.count()


def _session(sessions, method, *, balanced: bool, feedback: int):
    """A real session folder (written by the recorder) of three 100-step pendulum episodes; the last
    one balanced for its whole last 5 s, or not."""
    recorder = Recorder(
        sessions / f"20261213-{next(_NUMBERS):06d}-pendulum-{method}-{feedback:04x}",
        {"env": "pendulum", "method": method, "config": {"hz": 20.0}},
    )
    step = 0
    for episode in (1, 2, 3):
        for t in range(100):
            step += 1
            theta = 0.05 if (episode == 3 and balanced) else math.pi
            recorder.step(
                {
                    "step": step,
                    "episode": episode,
                    "t": t,
                    "eval": False,
                    "h": np.array([1.0 if t < feedback // 3 else 0.0]),
                    "state": np.array([theta, 0.0]),
                    "obs": np.zeros((64, 64), np.uint8),
                }
            )
        recorder.episode(
            {
                "episode": episode,
                "eval": 0,
                "return": -100.0 * (4 - episode) * (1 if balanced else 2),
                "length": 100,
                "feedback_steps": feedback // 3,
                "first_step": step - 99,
                "duration_s": 5.0,
                "wall_end": 0.0,
            }
        )
    recorder.close()
    return recorder.folder.name


def test_the_study_report_tallies_success_feedback_workload_and_preference(tmp_path):
    study = _study(tmp_path)
    studies, sessions = tmp_path / "studies", tmp_path / "sessions"
    for pid, preferred, reason in (("P01", "dcoach", "it felt natural"), ("P02", "dcoach", "less tiring")):
        protocol = Protocol(study, pid, studies)
        protocol.answer("consent", {"agree": True})
        protocol.answer("form", FORM)
        for i, method in enumerate(protocol.order):
            protocol.answer(f"instructions:{i}")
            protocol.start_session(_session(sessions, method, balanced=False, feedback=3))
            protocol.finish_session()
            protocol.start_session(
                _session(sessions, method, balanced=method == "dcoach" or pid == "P01", feedback=30 if method == "dcoach" else 60)
            )
            protocol.finish_session()
            protocol.answer(f"tlx:{i}", {**TLX, "frustration": 20 if method == "dcoach" else 70})
        protocol.answer("preference", {"choice": preferred, "reason": reason})
        assert protocol.done
    summary = write_study_report(study, studies, sessions, tmp_path / "report")
    assert summary["participants"] == summary["finished"] == 2 and summary["preference"] == {"dcoach": 2, "hg_dagger": 0}
    assert summary["conditions"]["dcoach"]["succeeded_at_the_end"] == 2
    assert summary["conditions"]["hg_dagger"]["succeeded_at_the_end"] == 1
    assert summary["conditions"]["dcoach"]["feedback_steps_mean"] == 30 and summary["conditions"]["hg_dagger"]["feedback_steps_mean"] == 60
    rows = list(csv.DictReader(open(tmp_path / "report" / "episodes.csv")))
    assert len(rows) == 2 * 2 * 3  # participants x conditions x episodes of the teaching sessions (not practice)
    assert {(r["participant"], r["condition"], r["position"]) for r in rows} == {
        ("P01", "dcoach", "1"),
        ("P01", "hg_dagger", "2"),
        ("P02", "hg_dagger", "1"),
        ("P02", "dcoach", "2"),
    }
    answers = list(csv.DictReader(open(tmp_path / "report" / "answers.csv")))
    assert sum(a["questionnaire"] == "tlx" for a in answers) == 2 * 2 * 6
    assert {a["value"] for a in answers if a["item"] == "reason"} == {"it felt natural", "less tiring"}
    for name in ("curves.png", "success.png", "tlx.png"):
        assert (tmp_path / "report" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (tmp_path / "report" / "report.md").read_text()
    assert "| dcoach | 2 | 2 | 30 |" in text and "P02 | hg_dagger -> dcoach | done" in text
    cli = subprocess.run(
        [
            sys.executable,
            "-m",
            "studio.cli",
            "report",
            "--study",
            "pilot",
            "--studies",
            str(studies),
            "--sessions",
            str(sessions),
            "--out",
            str(tmp_path / "cli"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert cli.returncode == 0 and "# Study pilot" in cli.stdout, cli.stderr


def test_success_on_the_recorded_state():
    hz = 20.0
    upright = np.zeros((200, 2))
    assert episode_success("pendulum", upright, hz)
    wobbly = upright.copy()
    wobbly[-50, 0] = 0.5
    assert not episode_success("pendulum", wobbly, hz)
    assert episode_success("pendulum", np.full((200, 2), 2 * math.pi + 0.1), hz)  # angles wrap
    assert episode_success("mountaincar", np.array([[-0.5, 0.0], [0.46, 0.01]]), hz)
    assert not episode_success("mountaincar", np.array([[-0.5, 0.0], [0.3, 0.01]]), hz)
