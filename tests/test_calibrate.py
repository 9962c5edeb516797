"""`studio calibrate`: a served session measured for a few seconds writes a costs file that
`learner_costs_from` reads back and `studio simulate --learner-costs` spends; bad flags stop it before it
serves anything, with `studio: error:` and exit code 2; the arithmetic is the one benchmarks/realtime.py
--write-costs uses."""

import importlib.util
import io
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import run_cli

from studio.core.errors import StudioError
from studio.learners.schedule import COST_FIELDS, LearnerCosts, learner_costs_from
from studio.runs import calibrate

ROOT = Path(__file__).resolve().parents[1]


def _studio(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "studio.cli", *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def test_a_short_calibration_writes_costs_that_simulate_spends(tmp_path):
    out = tmp_path / "costs.json"
    result = _studio("calibrate", "--seconds", "4", "--out", out)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "measuring" in result.stderr  # the progress line
    for name in COST_FIELDS:  # the table: measured beside built-in
        assert name in result.stdout
    assert "built-in" in result.stdout and f"--learner-costs {out}" in result.stdout
    record = json.loads(out.read_text())
    costs = learner_costs_from(record)
    for name in COST_FIELDS:
        value = getattr(costs, name)
        assert math.isfinite(value) and value > 0, (name, value)
    measured = record["measured"]
    assert measured["command"] == f"studio calibrate --seconds 4 --out {out}"
    assert measured["date"][:4].isdigit() and measured["machine"] and measured["env"] == "pendulum"
    assert measured["seconds"] >= 4 and measured["steps"] > 40 and measured["presses"] >= 2
    assert measured["wm_updates_per_step"] > 0 and measured["frames_per_second"] > 0
    assert [p.name for p in tmp_path.iterdir()] == ["costs.json"]  # no temporary file left beside it

    sim = tmp_path / "sim"
    result = _studio(
        "simulate",
        "--env",
        "pendulum",
        "--steps",
        "40",
        "--seeds",
        "1",
        "--eval-every",
        "20",
        "--eval-episodes",
        "1",
        "--episode-steps",
        "20",
        "--learner-costs",
        out,
        "--out",
        sim,
        "--quiet",
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads((sim / "summary.json").read_text())
    assert summary["config"]["costs"] == costs.to_dict()


@pytest.fixture
def no_measurement(monkeypatch):
    """Fail the test if the command gets as far as serving."""

    def refuse(*args, **kwargs):
        raise AssertionError("the measurement started")

    monkeypatch.setattr(calibrate, "measure", refuse)


def _refused(tmp_path, *args, message):
    before = sorted(tmp_path.rglob("*"))
    result = run_cli("calibrate", *args)
    assert result.returncode == 2, (args, result.stdout, result.stderr)
    assert "studio: error:" in result.stderr and message in result.stderr, (args, result.stderr)
    assert sorted(tmp_path.rglob("*")) == before, "something was written"


def test_a_bad_out_is_refused_before_serving(tmp_path, no_measurement):
    folder = tmp_path / "a-folder"
    folder.mkdir()
    a_file = tmp_path / "a-file"
    a_file.write_text("")
    _refused(tmp_path, "--out", folder, message="is a folder")
    _refused(tmp_path, "--out", a_file / "costs.json", message="does not exist")
    _refused(tmp_path, "--out", tmp_path / "missing" / "costs.json", message="does not exist")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_an_unwritable_out_is_refused_before_serving(tmp_path, no_measurement):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        _refused(tmp_path, "--out", locked / "costs.json", message="not writable")
    finally:
        locked.chmod(0o700)


@pytest.mark.parametrize("seconds", ["0", "-5", "1", "nan", "inf"])
def test_bad_seconds_are_refused_before_serving(tmp_path, no_measurement, seconds):
    _refused(tmp_path, "--seconds", seconds, "--out", tmp_path / "costs.json", message="--seconds must be")


def test_seconds_that_are_no_number_are_an_argparse_error(tmp_path, no_measurement):
    result = run_cli("calibrate", "--seconds", "soon", "--out", tmp_path / "costs.json")
    assert result.returncode == 2 and "invalid float value" in result.stderr
    assert not any(tmp_path.iterdir())


def _status(step, wm, updates, rows, update_s, feature_s, seconds):
    return {
        "step": step,
        "learner": {
            "seconds": seconds,
            "wm_iterations": wm,
            "policy_updates": updates,
            "features_computed": rows,
            "update_seconds": update_s,
            "feature_seconds": feature_s,
        },
    }


START = _status(100, 10, 50, 20, 0.2, 0.05, {"world_model": 1.0, "policy": 0.5, "publish": 0.1, "idle": 0.2})
END = _status(1300, 430, 1450, 320, 4.4, 0.5, {"world_model": 41.0, "policy": 18.5, "publish": 2.5, "idle": 0.2})


def test_the_reading_is_learner_costs_measured_of_the_status_differences():
    reading = calibrate.LearnerReading.between(START, END, 60.0)
    assert reading.steps == 1200
    assert reading.shares == pytest.approx({"world_model": 40 / 60, "policy": 18 / 60, "publish": 2.4 / 60, "idle": 0.0})
    assert reading.wm_per_step == pytest.approx(420 / 1200)
    assert reading.update_ms == pytest.approx(4.2 / 1400 * 1000) and reading.row_ms == pytest.approx(0.45 / 300 * 1000)
    expected = LearnerCosts.measured(
        period_ms=50.0,
        shares=reading.shares,
        wm_per_step=420 / 1200,
        updates_per_step=1400 / 1200,
        rows_per_step=300 / 1200,
        update_ms=3.0,
        row_ms=1.5,
    )
    assert reading.costs().to_dict() == pytest.approx(expected.to_dict())
    # a window without world-model training cannot give the table
    with pytest.raises(StudioError, match="no world-model iterations"):
        calibrate.LearnerReading.between(START, {**END, "learner": {**END["learner"], "wm_iterations": 10}}, 60.0).costs()


def test_realtime_benchmark_writes_its_costs_with_the_same_code(tmp_path):
    """benchmarks/realtime.py --write-costs: one copy of the arithmetic and of the file."""
    spec = importlib.util.spec_from_file_location("realtime_under_test", ROOT / "benchmarks" / "realtime.py")
    realtime = importlib.util.module_from_spec(spec)
    path_before = list(sys.path)
    try:
        spec.loader.exec_module(realtime)  # it puts benchmarks/ and tests/ on sys.path for its own imports
    finally:
        sys.path[:] = path_before
    reading = calibrate.LearnerReading.between(START, END, 60.0)
    assert realtime.timed_costs(START, END) == pytest.approx((reading.update_ms, reading.row_ms))
    path = tmp_path / "costs.json"
    realtime.write_costs(
        path,
        reading.shares,
        wm_per_step=reading.wm_per_step,
        updates_per_step=reading.updates_per_step,
        rows_per_step=reading.rows_per_step,
        update_ms=reading.update_ms,
        row_ms=reading.row_ms,
        log=io.StringIO(),
        command="python benchmarks/realtime.py --write-costs costs.json",
    )
    record = json.loads(path.read_text())
    assert learner_costs_from(record).to_dict() == pytest.approx(reading.costs().to_dict())
    assert record["measured"]["command"] == "python benchmarks/realtime.py --write-costs costs.json"
