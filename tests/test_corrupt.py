"""Damaged files get clear messages, never a traceback, and change nothing."""

import hashlib

from helpers import record_session, run_cli

from studio.study.config import StudyPlan, new_study, write_study


def _fingerprint(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


def test_damaged_session_files_get_clear_messages_and_stay_as_they_were(tmp_path):
    sessions = tmp_path / "sessions"
    good = record_session(sessions, episode_steps=20, key="ArrowRight", h=1.0, before=0.5, hold=0.5, after=1.5)
    broken_chunk = record_session(sessions, episode_steps=20, key="ArrowLeft", h=-1.0, before=0.5, hold=0.5, after=1.5)
    (broken_chunk / "steps" / "000001.npz").write_bytes(b"PK\x03\x04 not really a zip")
    no_metadata = sessions / "20261213-000000-pendulum-dcoach-0000"
    (no_metadata / "steps").mkdir(parents=True)
    bad_metadata = sessions / "20261213-000001-pendulum-dcoach-0001"
    bad_metadata.mkdir()
    (bad_metadata / "session.json").write_text('{"id": "trunc')
    with open(good / "episodes.csv", "a") as f:
        f.write("7,0,-12.5,2")  # a row cut short
    before = _fingerprint(tmp_path)

    listing = run_cli("sessions", "--sessions", str(sessions))
    assert listing.returncode == 0 and "unreadable" in listing.stdout and good.name in listing.stdout
    for args, complaint in (
        (("export", broken_chunk.name), "cannot be read"),
        (("export", broken_chunk.name, "--format", "minari"), "cannot be read"),
        (("replay", broken_chunk.name, "--port", "18123"), "cannot be read"),
        (("export", no_metadata.name), "no session"),
        (("replay", no_metadata.name), "no session"),
        (("export", bad_metadata.name), "cannot be read"),
        (("serve", "--resume", bad_metadata.name, "--no-browser-ui"), "cannot be read"),
        (("serve", "--resume", no_metadata.name, "--no-browser-ui"), "no session"),
    ):
        result = run_cli(*args, "--sessions", str(sessions), *(["--out", str(tmp_path / "out")] if args[0] == "export" else []))
        assert result.returncode == 2 and complaint in result.stderr and "Traceback" not in result.stderr, (args, result.stderr)
    exported = run_cli("export", good.name, "--sessions", str(sessions), "--out", str(tmp_path / "out"))
    assert exported.returncode == 0  # the cut-short episodes.csv row is left out, the rest exports
    after = {k: v for k, v in _fingerprint(tmp_path).items() if not k.startswith("out/")}
    assert after == before  # nothing was changed by any reader


def test_a_study_with_an_unknown_participant_or_a_broken_file(tmp_path):
    studies = tmp_path / "studies"
    write_study(studies, new_study("pilot", StudyPlan(participants=2, time_limit_s=60, practice_s=0, episode_seconds=5)))
    for participant, complaint in (("P09", "not in study"), ("../P01", "use 1-32 letters"), ("Alice", "bad participant id")):
        result = run_cli(
            "serve",
            "--study",
            "pilot",
            "--participant",
            participant,
            "--studies",
            str(studies),
            "--sessions",
            str(tmp_path / "sessions"),
            "--no-browser-ui",
        )
        assert result.returncode == 2 and complaint in result.stderr and "Traceback" not in result.stderr, result.stderr
    (studies / "pilot" / "study.json").write_text('{"name": "pilot", "version": 1}')
    result = run_cli("serve", "--study", "pilot", "--participant", "P01", "--studies", str(studies), "--no-browser-ui")
    assert result.returncode == 2 and "missing field" in result.stderr
    assert not (tmp_path / "sessions").exists()  # nothing was started
