"""A whole study of two participants, each taught by a scripted teacher in lockstep while the test
answers the questionnaires over the API; one server is killed mid-protocol and resumes at the right
step; the report has the counterbalanced orders, the questionnaire rows and the plots. Scripted
runs are pilot runs (--pilot): everything they write stays in studies/NAME/pilot, out of the
participants' files, status and report."""

import csv
import json
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request

from helpers import free_port, wait_until

from studio.sessions.catalog import list_sessions, read_metadata, session_folder

FORM = {"age_range": "25-34", "handedness": "left", "video_games": "a lot", "robots": "none", "machine_learning": "some"}
TLX = {"mental": 40, "physical": 5, "temporal": 30, "performance": 25, "effort": 45, "frustration": 15}


def _studio(*args):
    return subprocess.Popen([sys.executable, "-m", "studio.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _get(port, path):
    try:
        return json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=5).read())
    except (OSError, ValueError):
        return None


def _post(port, path, body):
    request = urllib.request.Request(
        f"http://127.0.0.1:{port}{path}", data=json.dumps(body).encode(), headers={"Content-Type": "application/json"}, method="POST"
    )
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def _answer(state):
    kind = state["kind"]
    if kind == "consent":
        return {"agree": True}
    if kind == "form":
        return FORM
    if kind == "tlx":
        return {**TLX, "frustration": 15 if state["method"] == "dcoach" else 65}
    if kind == "preference":
        return {"choice": "dcoach", "reason": "pushing felt easier than driving"}
    return {}


def _serve(port, root, participant):
    return _studio(
        "serve",
        "--study",
        "pilot",
        "--participant",
        participant,
        "--pilot",
        "--no-browser-ui",
        "--clock",
        "lockstep",
        "--allow-scripted-teacher",
        "--api-port",
        str(port),
        "--studies",
        str(root / "studies"),
        "--eval-every",
        "100000",
        "--eval-episodes",
        "1",
    )


def _run_participant(root, participant, *, crash_at=None):
    port = free_port()
    serve = _serve(port, root, participant)
    teach = _studio("teach", "--url", f"http://127.0.0.1:{port}", "--follow", "--wait-seconds", "20", "--quiet")
    seen = []
    try:
        deadline = time.monotonic() + 400
        while time.monotonic() < deadline:
            state = _get(port, "/api/study")
            if state is None:
                assert serve.poll() is None, serve.stderr.read()[-3000:]
                time.sleep(0.2)
                continue
            if not seen or seen[-1] != state["phase"]:
                seen.append(state["phase"])
            if state["phase"] == crash_at:  # the server dies mid-protocol; its successor resumes here
                serve.send_signal(signal.SIGKILL)
                serve.wait(timeout=30)
                crash_at = None
                serve = _serve(port, root, participant)
                assert wait_until(lambda: _get(port, "/api/study") is not None, 60)
                assert _get(port, "/api/study")["phase"] == seen[-1]
                continue
            if state["kind"] in ("practice", "teach"):
                assert state["remaining_s"] <= state["limit_s"]
                time.sleep(0.2)
                continue
            if state["kind"] == "done":
                break
            status, reply = _post(port, "/api/study/answer", {"phase": state["phase"], "answer": _answer(state)})
            assert status == 200, reply
        assert serve.wait(timeout=60) == 0
        assert teach.wait(timeout=120) == 0, teach.stderr.read()[-3000:]
    finally:
        for process in (serve, teach):
            if process.poll() is None:
                process.kill()
    return seen


def test_a_study_of_two_scripted_participants_with_a_crash_in_between(tmp_path):
    made = subprocess.run(
        [
            sys.executable,
            "-m",
            "studio.cli",
            "study",
            "init",
            "pilot",
            "--participants",
            "2",
            "--env",
            "mountaincar",
            "--time-limit",
            "6",
            "--practice",
            "2",
            "--episode-seconds",
            "3",
            "--studies",
            str(tmp_path / "studies"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert made.returncode == 0, made.stderr
    first = _run_participant(tmp_path, "P01")
    assert first == [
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
    second = _run_participant(tmp_path, "P02", crash_at="tlx:0")
    assert second[-1] == "done" and second.count("tlx:0") == 1

    pilot = tmp_path / "studies" / "pilot" / "pilot"
    progress = {p: json.loads((pilot / "participants" / f"{p}.json").read_text()) for p in ("P01", "P02")}
    assert progress["P01"]["order"] == ["dcoach", "hg_dagger"] and progress["P02"]["order"] == ["hg_dagger", "dcoach"]
    sessions = pilot / "sessions"
    assert not (tmp_path / "studies" / "pilot" / "participants").exists() and not (tmp_path / "sessions").exists()
    for pid, state in progress.items():
        for position, condition in enumerate(state["conditions"]):
            for phase, limit in (("practice", 2), ("teach", 6)):
                folder = session_folder(sessions, condition["sessions"][phase])
                metadata = read_metadata(folder)
                assert (metadata["study"], metadata["condition"], metadata["phase"], metadata["participant"], metadata["pilot"]) == (
                    "pilot",
                    condition["method"],
                    phase,
                    pid,
                    True,
                )
                assert metadata["status"] == "complete" and metadata["steps"] == limit * 20  # the limit, in taught time
                assert metadata["form"] == FORM and metadata["position"] == position + 1
            questionnaire = json.loads((session_folder(sessions, condition["sessions"]["teach"]) / "questionnaire.json").read_text())
            assert questionnaire["tlx"] == condition["tlx"] and questionnaire["participant"] == pid
    assert len(list_sessions(sessions)) == 8

    def studio(*args):
        return subprocess.run(
            [sys.executable, "-m", "studio.cli", *args, "--studies", str(tmp_path / "studies")], capture_output=True, text=True, timeout=120
        )

    participants = studio("report", "--study", "pilot", "--out", str(tmp_path / "participants-report"))
    assert participants.returncode == 2 and "no participant has started yet" in participants.stderr
    status = studio("study", "status", "pilot")
    assert status.returncode == 0 and "2 not started (of 2)" in status.stdout and "pilot runs: 2" in status.stdout
    status = studio("study", "status", "pilot", "--pilot")
    assert status.returncode == 0 and "2 finished (of 2)" in status.stdout and status.stdout.count("5/5") == 2
    report = studio("report", "--study", "pilot", "--pilot", "--out", str(tmp_path / "report"))
    assert report.returncode == 0, report.stderr
    assert "# Study pilot: PILOT runs" in report.stdout and "| P02 | hg_dagger -> dcoach | done |" in report.stdout
    episodes = list(csv.DictReader(open(tmp_path / "report" / "episodes.csv")))
    assert len(episodes) == 2 * 2 * 2  # participants x conditions x two 3-s episodes in 6 s
    answers = list(csv.DictReader(open(tmp_path / "report" / "answers.csv")))
    counts = {q: sum(a["questionnaire"] == q for a in answers) for q in ("form", "tlx", "preference")}
    assert counts == {"form": 2 * 5, "tlx": 2 * 2 * 6, "preference": 2 * 2}
    frustration = {(a["participant"], a["condition"]): a["value"] for a in answers if a["item"] == "frustration"}
    assert frustration == {("P01", "dcoach"): "15", ("P01", "hg_dagger"): "65", ("P02", "dcoach"): "15", ("P02", "hg_dagger"): "65"}
    for name in ("curves.png", "success.png", "tlx.png"):
        assert (tmp_path / "report" / name).stat().st_size > 1000
