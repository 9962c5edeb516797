"""Running a study from start to finish: the status table, a participant's withdrawal, pilot runs
kept apart, the settings the study file pins (and serve's refusal of others), old study files, the
time estimate and the NASA-TLX movement record."""

import copy
import json
import subprocess
import sys

import pytest
from study_fixtures import FORM, TLX, record_session, take_part

from studio.core.config import serve_config
from studio.core.errors import StudioError
from studio.study.config import StudyPlan, StudySettings, load_study, new_study, validate, write_study
from studio.study.estimate import estimate
from studio.study.protocol import Protocol, participants_progress
from studio.study.report import write_study_report
from studio.study.runner import StudyRunner
from studio.study.status import format_status, study_status


def _studio(*args, stdin=None):
    return subprocess.run([sys.executable, "-m", "studio.cli", *args], capture_output=True, text=True, timeout=120, input=stdin)


def _setup(tmp_path, participants=3, settings=None, **values):
    plan = StudyPlan(**{**dict(participants=participants, time_limit_s=60, practice_s=10, episode_seconds=5), **values})
    study = new_study("pilot", plan, settings=settings)
    studies, sessions = tmp_path / "studies", tmp_path / "sessions"
    write_study(studies, study)
    return study, studies, sessions


def _tree(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def test_status_shows_each_participants_phase_sessions_minutes_and_answers(tmp_path):
    study, studies, sessions = _setup(tmp_path)
    take_part(study, studies, sessions, "P01")  # 4 sessions of 2 x 100 steps (practice: 1 x 100) at 20 Hz
    take_part(study, studies, sessions, "P02", until="tlx:0")
    rows = {r.participant: r for r in study_status(study, studies, sessions)}
    assert (rows["P01"].phase, rows["P01"].sessions, rows["P01"].answers, rows["P01"].answers_due) == ("done", 4, 5, 5)
    assert rows["P01"].taught_s == pytest.approx(2 * (100 + 200) / 20)
    assert (rows["P02"].phase, rows["P02"].sessions, rows["P02"].missing) == ("tlx:0", 2, ["tlx:0", "tlx:1", "preference"])
    assert rows["P03"].phase == "not started"
    shown = _studio("study", "status", "pilot", "--studies", str(studies), "--sessions", str(sessions))
    assert shown.returncode == 0, shown.stderr
    lines = {line.split()[0]: line for line in shown.stdout.splitlines() if line.startswith("P0")}
    assert lines["P01"].split()[4:9] == ["done", "4", "0.5", "min", "5/5"]  # 30 s taught
    assert "tlx:0, tlx:1, preference" in lines["P02"] and "2/5" in lines["P02"]
    assert "not started" in lines["P03"]
    assert "1 finished, 1 in progress, 1 not started (of 3)" in shown.stdout
    assert "unbalanced" in shown.stdout  # one AB finished, no BA yet


def test_withdrawal_deletes_the_data_keeps_who_and_when_and_the_report_says_so(tmp_path, capsys):
    study, studies, sessions = _setup(tmp_path)
    p01 = take_part(study, studies, sessions, "P01")
    take_part(study, studies, sessions, "P02")
    mine = [s for c in p01.state["conditions"] for s in c["sessions"].values()]
    orphan = record_session(sessions, "dcoach", [-100.0], participant="P01")  # e.g. left by a lockstep restart
    other_study = record_session(sessions, "dcoach", [-100.0], participant="P01", study="another")
    before = _tree(tmp_path)
    base = ["study", "withdraw", "pilot"]
    where = ["--studies", str(studies), "--sessions", str(sessions)]
    for participant, complaint in (("../x", "bad participant id '../x'"), ("P1", "bad participant id"), ("P09", "not in study")):
        refused = _studio(*base, participant, "--yes", *where)
        assert refused.returncode == 2 and complaint in refused.stderr and "Traceback" not in refused.stderr, refused.stderr
    declined = _studio(*base, "P01", *where, stdin="n\n")
    assert declined.returncode == 1 and "nothing was deleted" in declined.stdout and orphan in declined.stdout
    assert _tree(tmp_path) == before  # nothing changed by any of them

    done = _studio(*base, "P01", *where, stdin="y\n")
    assert done.returncode == 0, done.stderr
    assert not p01.path.exists()
    for session_id in mine + [orphan]:
        assert not (sessions / session_id).exists()
    assert (sessions / other_study).exists()  # another study's session of someone with the same id stays
    (record,) = json.loads((studies / "pilot" / "withdrawals.json").read_text())
    assert set(record) == {"participant", "withdrawn_at", "withdrawn_at_utc"} and record["participant"] == "P01"
    assert [p.participant for p in participants_progress(studies, study)] == ["P02"]

    rows = {r.participant: r for r in study_status(study, studies, sessions)}
    assert rows["P01"].phase == "withdrawn" and rows["P02"].phase == "done"
    summary = write_study_report(study, studies, sessions, tmp_path / "report")
    assert summary["withdrawn"] == ["P01"] and summary["participants"] == 1
    text = (tmp_path / "report" / "report.md").read_text()
    assert "| P01 | dcoach -> hg_dagger | withdrawn" in text and "Withdrawn on request" in text
    assert "P01" not in (tmp_path / "report" / "answers.csv").read_text()
    again = _studio(*base, "P01", "--yes", *where)
    assert again.returncode == 0 and "withdrew already" in again.stdout
    from studio.cli import main

    assert (
        main(
            ["serve", "--study", "pilot", "--participant", "P01", "--studies", str(studies), "--sessions", str(sessions), "--no-browser-ui"]
        )
        == 2
    )
    assert "P01 withdrew" in capsys.readouterr().err


def test_pilot_runs_are_kept_apart_from_the_participants(tmp_path):
    study, studies, sessions = _setup(tmp_path)
    pilot_sessions = studies / "pilot" / "pilot" / "sessions"
    pilot = take_part(study, studies, pilot_sessions, "P01", pilot=True)
    assert pilot.path == studies / "pilot" / "pilot" / "participants" / "P01.json"
    assert not (studies / "pilot" / "participants").exists() and not sessions.exists()
    assert participants_progress(studies, study) == []
    with pytest.raises(StudioError, match="no participant has started"):
        write_study_report(study, studies, sessions, tmp_path / "report")
    take_part(study, studies, sessions, "P02")
    summary = write_study_report(study, studies, sessions, tmp_path / "report")
    assert summary["participants"] == 1 and summary["pilot_runs"] == 1
    assert "1 pilot run(s) in studies/pilot/pilot are not in this report" in (tmp_path / "report" / "report.md").read_text()
    piloted = write_study_report(study, studies, pilot_sessions, tmp_path / "pilot-report", pilot=True)
    assert piloted["participants"] == 1 and piloted["pilot"]
    assert (tmp_path / "pilot-report" / "report.md").read_text().startswith("# Study pilot: PILOT runs")
    text = format_status(study, study_status(study, studies, sessions), pilot_runs=1)
    assert "P01" in text and "not started" in text.splitlines()[2] and "pilot runs: 1" in text
    status = _studio("study", "status", "pilot", "--pilot", "--studies", str(studies))
    assert status.returncode == 0 and "PILOT" in status.stdout and " done " in status.stdout.splitlines()[2]


class _Session:
    def __init__(self, config, resume=None, metadata=None):
        self.config, self.resume, self.metadata = config, resume, metadata
        self.id, self.running, self.closed = f"fake-{config.method}", True, None
        self.view = type("View", (), {"taught_seconds": 0.0})()

    def set_running(self, running):
        self.running = running

    def close(self, status="complete"):
        self.closed = status


def test_the_runner_applies_the_pinned_settings_and_marks_a_pilot(tmp_path):
    study, studies, _ = _setup(
        tmp_path, arch="mless", hz=10.0, settings=StudySettings(feature_refresh=5), seed=7, seed_per_participant=True
    )
    made = []
    base = serve_config(sessions_dir=str(tmp_path / "pilot-sessions"))  # serve's defaults: 20 Hz, full, seed 0
    runner = StudyRunner(
        study,
        "P02",
        studies=studies,
        base=base,
        pilot=True,
        make_session=lambda config, resume=None, metadata=None: made.append(_Session(config, resume, metadata)) or made[-1],
    )
    try:
        runner.answer("consent", {"agree": True})
        runner.answer("form", FORM)
        state = runner.answer("instructions:0")
        assert state["kind"] == "practice" and state["pilot"] is True
    finally:
        runner.close()
    (session,) = made
    config = session.config
    assert (config.hz, config.seed, config.model.arch, config.world_model.feature_refresh, config.episode_steps) == (
        10.0,
        8,
        "mless",
        5,
        50,
    )
    assert (config.method, config.participant, config.env) == ("hg_dagger", "P02", "pendulum")
    assert session.metadata["pilot"] is True and session.closed == "interrupted"
    assert (studies / "pilot" / "pilot" / "participants" / "P02.json").exists()
    assert not (studies / "pilot" / "participants").exists()


def test_serve_refuses_flags_that_contradict_the_study_file(tmp_path, capsys):
    from studio.cli import main  # in this process: serve imports torch, once

    _, studies, sessions = _setup(tmp_path, hz=10.0, seed=3)
    common = [
        "serve",
        "--study",
        "pilot",
        "--participant",
        "P01",
        "--studies",
        str(studies),
        "--sessions",
        str(sessions),
        "--no-browser-ui",
    ]
    for flags, complaint in (
        (["--hz", "20"], "--hz 20.0 contradicts study pilot, which pins hz = 10.0"),  # serve's default, typed
        (["--arch", "dpl"], "--arch dpl contradicts study pilot, which pins arch = full"),
        (["--seed", "0"], "--seed 0 contradicts study pilot, which pins seed = 3 for P01"),
        (["--episode-steps", "100"], "pins episode_steps = 50 (episode_seconds 5 x hz 10)"),
        (["--wm-updates-per-step", "2"], "pins wm_updates_per_step = None"),
        (["--env", "mountaincar"], "drop --env"),
        (["--clock", "lockstep"], "add --pilot"),
        (["--allow-scripted-teacher"], "a scripted teacher is no participant"),
        (["--pilot"], "--pilot records its sessions in"),
    ):
        code, stderr = main([*common, *flags]), capsys.readouterr().err
        assert code == 2 and complaint in stderr, (flags, stderr)
    assert not sessions.exists()  # nothing was started


def test_old_study_files_load_with_the_settings_serve_used_then(tmp_path):
    data = new_study("old", StudyPlan(participants=2, time_limit_s=60, practice_s=0, episode_seconds=5)).to_dict()
    old = copy.deepcopy(data)
    old["version"] = 1
    del old["settings"]
    for entry in old["participants"]:
        del entry["seed"]
    study = validate(old, source="study.json")
    assert study.version == 1 and study.settings == StudySettings() and study.seed("P02") == 0
    assert study.pinned("P01") == {
        "arch": "full",
        "precision": "auto",
        "hz": 20.0,
        "wm_updates_per_step": None,
        "feature_refresh": 20,
        "policy_share": 0.6,
        "wm_floor": 0.0,
        "credit_steps": 1,
        "reaction_steps": 0,
        "press_reaction": 0.0,
        "rest_after": 0,
        "seed": 0,
        "episode_steps": 100,
    }
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "study.json").write_text(json.dumps(old))
    assert load_study(tmp_path, "old") == study
    shown = _studio("study", "show", "old", "--studies", str(tmp_path))
    assert shown.returncode == 0 and "version-1 file" in shown.stdout and '"version": 2' in shown.stdout
    for change, complaint in (
        (lambda d: d.update(settings=data["settings"]), "a version-1 file has no settings"),
        (lambda d: d["participants"][0].update(seed=1), "unknown field"),
    ):
        broken = copy.deepcopy(old)
        change(broken)
        with pytest.raises(StudioError, match=complaint):
            validate(broken, source="study.json")
    earlier = copy.deepcopy(data)  # a version-2 file from before the world-model floor: it runs without one
    del earlier["settings"]["wm_floor"]
    assert data["settings"]["wm_floor"] == 0.3 and validate(earlier, source="study.json").settings.wm_floor == 0.0
    for change, complaint in (
        (lambda d: d.pop("settings"), "missing field"),
        (lambda d: d["settings"].update(hz=0), "settings.hz must be"),
        (lambda d: d["settings"].update(arch="big"), "settings.arch must be"),
        (lambda d: d["settings"].update(policy_share=0), "settings.policy_share"),
        (lambda d: d["settings"].update(wm_floor=-0.1), "settings.wm_floor"),
        (lambda d: d["settings"].update(feature_refresh=2.5), "settings.feature_refresh"),
        (lambda d: d["settings"].pop("precision"), "settings must be an object"),
        (lambda d: d["participants"][1].update(seed=-1), "seed must be"),
    ):
        broken = copy.deepcopy(data)
        change(broken)
        with pytest.raises(StudioError, match=complaint):
            validate(broken, source="study.json")


def test_show_estimates_the_time_per_participant(tmp_path):
    study = new_study("paper", StudyPlan())  # 8 participants, the paper's 500 s, 60 s practice, 20 s episodes
    parts = {p.what: p for p in estimate(study)}
    assert parts["teaching"].total_s == 1000 and parts["practice"].total_s == 120 and "10000 steps at 20 Hz" in parts["teaching"].detail
    allowances = 120 + 90 + 2 * 60 + 2 * 120 + 90 + 4 * 15  # consent, form, instructions, NASA-TLX, preference, starts
    assert sum(p.total_s for p in parts.values()) == 1120 + allowances
    write_study(tmp_path, study)
    shown = _studio("study", "show", "paper", "--studies", str(tmp_path))
    assert shown.returncode == 0 and "time per participant: about 31 min (19 min of it timed teaching" in shown.stdout
    assert "P04  hg_dagger -> dcoach  seed 0" in shown.stdout


def test_the_tlx_answer_records_which_sliders_were_moved(tmp_path):
    study, studies, sessions = _setup(tmp_path)
    protocol = take_part(study, studies, sessions, "P01", until="tlx:0")
    with pytest.raises(StudioError, match="move every slider .not moved yet: frustration"):
        protocol.answer("tlx:0", {**TLX, "moved": [s for s in TLX if s != "frustration"]})
    with pytest.raises(StudioError, match="moved must list scales"):
        protocol.answer("tlx:0", {**TLX, "moved": ["colour"]})
    protocol.answer("tlx:0", {**TLX, "moved": list(reversed(TLX))})
    saved = json.loads(protocol.path.read_text())["conditions"][0]
    assert saved["tlx"] == TLX and saved["tlx_moved"] == list(TLX)  # in the scales' order
    reloaded = Protocol(study, "P01", studies)
    reloaded.answer("instructions:1")
