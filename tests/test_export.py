"""`studio export`: a recorded session as CSV and as a Minari dataset that loads back losslessly."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
from helpers import record_session

from studio.sessions.export import export_csv, export_minari
from studio.sessions.recorder import read_steps


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A short real-time mountain-car session with a held key in the middle (three 20-step episodes and a bit)."""
    return record_session(tmp_path_factory.mktemp("sessions"), episode_steps=20, key="ArrowRight", h=1.0, before=1.2, hold=0.6, after=1.6)


def test_csv_has_one_row_per_step_with_feedback_and_source(recorded, tmp_path):
    steps = read_steps(recorded)
    written = export_csv(recorded, tmp_path)
    assert [p.name for p in written] == ["steps.csv", "episodes.csv"]
    rows = list(csv.DictReader(open(tmp_path / "steps.csv")))
    assert [int(r["step"]) for r in rows] == steps["step"].tolist()
    assert [float(r["h_0"]) for r in rows] == steps["h"][:, 0].tolist()
    corrected = [r for r in rows if r["h_0"] == "1.0"]
    assert len(corrected) >= 8 and {r["source"] for r in corrected} == {"keyboard"}
    assert {r["client"] for r in corrected} == {"tab-1"}
    assert float(rows[5]["state_0"]) == steps["state"][5, 0] and rows[5]["teacher_action_0"] == ""
    assert "obs" not in rows[0]
    assert (tmp_path / "episodes.csv").read_text() == (recorded / "episodes.csv").read_text()


def test_minari_dataset_loads_back_losslessly(recorded, tmp_path, monkeypatch):
    import minari

    steps = read_steps(recorded)
    dataset_id, path = export_minari(recorded, tmp_path)
    assert path.is_dir()
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    dataset = minari.load_dataset(dataset_id)
    episodes = list(dataset.iterate_episodes())
    assert len(episodes) == len(np.unique(steps["episode"])) >= 3
    assert sum(len(e.actions) for e in episodes) == len(steps["step"]) == dataset.total_steps
    offset = 0
    for k, episode in enumerate(episodes):
        length = len(episode.actions)
        part = slice(offset, offset + length)
        np.testing.assert_array_equal(episode.observations[:-1], steps["obs"][part])  # lossless
        np.testing.assert_array_equal(episode.actions, steps["executed_action"][part])
        np.testing.assert_array_equal(episode.rewards, steps["reward"][part])
        np.testing.assert_array_equal(episode.infos["h"][1:], steps["h"][part])
        np.testing.assert_array_equal(episode.infos["predicted"][1:], steps["predicted"][part])
        sources = [s.decode() if isinstance(s, bytes) else str(s) for s in episode.infos["source"][1:]]
        assert sources == steps["source"][part].tolist()
        complete = k < len(episodes) - 1
        if complete:  # a finished episode ends on its recorded last observation, cut off at 20 steps
            assert length == 20 and episode.truncations[-1] and not episode.terminations[-1]
            assert bool(episode.infos["terminal_observation_recorded"][0])
            with np.load(recorded / "terminal" / f"{int(steps['episode'][offset]):06d}.npz") as terminal:
                np.testing.assert_array_equal(episode.observations[-1], terminal["obs"])
        offset += length
    assert episodes[-1].truncations[-1]  # the session closed mid-episode: truncated


def test_the_cli_exports_and_refuses_bad_ids(recorded, tmp_path):
    sessions = recorded.parent
    ok = subprocess.run(
        [
            sys.executable,
            "-m",
            "studio.cli",
            "export",
            recorded.name,
            "--sessions",
            str(sessions),
            "--format",
            "minari",
            "--out",
            str(tmp_path / "m"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert ok.returncode == 0 and "minari.load_dataset" in ok.stdout, ok.stderr
    again = subprocess.run(
        [
            sys.executable,
            "-m",
            "studio.cli",
            "export",
            recorded.name,
            "--sessions",
            str(sessions),
            "--format",
            "minari",
            "--out",
            str(tmp_path / "m"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert again.returncode == 2 and "exists already" in again.stderr
    for bad in ("../x", "no-such-session"):
        result = subprocess.run(
            [sys.executable, "-m", "studio.cli", "export", bad, "--sessions", str(sessions)], capture_output=True, text=True, timeout=120
        )
        assert (
            result.returncode == 2
            and "Traceback" not in result.stderr
            and ("bad session id" in result.stderr or "no session" in result.stderr)
        )
    assert json.loads((recorded / "session.json").read_text())["status"] == "complete"  # untouched
