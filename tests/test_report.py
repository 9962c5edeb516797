"""`studio report`: files, one row per run, the reference normalisation, bad input."""

import csv
import json
import subprocess
import sys

import pytest

from studio.cli import main
from studio.core.config import ImitationConfig, SimulateConfig, WorldModelConfig
from studio.runs.simulate import run, write_outputs

TINY = dict(
    env="pendulum",
    steps=40,
    eval_every=20,
    eval_episodes=1,
    episode_steps=20,
    world_model=WorldModelConfig(updates_per_step=0.0),  # no world-model training: not what is tested
    imitation=ImitationConfig(episode_end_iterations=5, replay_start=5),
)


def test_drawing_a_report_never_loads_torch():
    """report and the sweep report read summary.json files: their import leaves torch and the learning rules out."""
    code = (
        "import sys, studio.results.report, studio.sweep.report, studio.results.curves; "
        "loaded = [m for m in ('torch', 'studio.runs.simulate', 'studio.learners.base') if m in sys.modules]; "
        "assert not loaded, loaded"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two tiny finished runs: D-COACH with 1 seed, HG-DAgger with 2."""
    root = tmp_path_factory.mktemp("runs")
    folders = {}
    for method, seeds in (("dcoach", (0,)), ("hg_dagger", (0, 1))):
        summary, results = run(SimulateConfig(method=method, seeds=seeds, **TINY), show_progress=False)
        folders[method] = root / f"{method}_full"
        write_outputs(folders[method], summary, results)
    return folders


def test_report_writes_one_row_per_run_normalised_to_the_reference(runs, tmp_path, capsys):
    out = tmp_path / "report"
    code = main(
        [
            "report",
            str(runs["dcoach"]),
            str(runs["hg_dagger"]),
            "--out",
            str(out),
            "--normalize-to",
            str(runs["hg_dagger"]),
            "--title",
            "tiny",
        ]
    )
    assert code == 0, capsys.readouterr().err
    for name in ("curves.png", "table.md", "table.csv", "report.json"):
        assert (out / name).exists(), name
    assert (out / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    rows = list(csv.DictReader(open(out / "table.csv")))
    assert [r["method"] for r in rows] == ["dcoach", "hg_dagger"]
    assert [r["seeds"] for r in rows] == ["1", "2"]
    assert float(rows[1]["vs_reference"]) == 1.0
    for r in rows:
        assert float(r["final_normalized_min"]) <= float(r["final_normalized_mean"]) + 1e-6
        assert float(r["final_normalized_mean"]) <= float(r["final_normalized_max"]) + 1e-6
        summary = json.loads((runs[r["method"]] / "summary.json").read_text())
        later = [p["normalized_mean"] for p in summary["curve"] if p["step"] > 0]
        assert abs(float(r["curve_normalized_mean"]) - sum(later) / len(later)) < 1e-9
        assert r["steps_to_reach"] == "never" or int(r["steps_to_reach"]) in (0, 20, 40)

    report = json.loads((out / "report.json").read_text())
    assert [row["run"] for row in report["rows"]] == ["dcoach_full", "hg_dagger_full"]
    assert report["rows"][1]["vs_reference"] == 1.0
    one_seed = report["rows"][0]
    assert one_seed["final_normalized_min"] == one_seed["final_normalized_max"]
    assert abs(one_seed["final_normalized_min"] - one_seed["final_normalized_mean"]) < 1e-6

    table = (out / "table.md").read_text()
    assert "(R - R_random) / (R_ref - R_random)" in table and "vs hg_dagger_full" in table
    body = [line.split(" | ") for line in table.splitlines() if line.startswith("| ") and " | full | " in line]
    assert [cells[1] for cells in body] == ["dcoach", "hg_dagger"]


def test_report_without_a_reference_has_no_reference_column(runs, tmp_path):
    out = tmp_path / "report"
    assert main(["report", str(runs["dcoach"]), "--out", str(out)]) == 0
    assert "R_ref" not in (out / "table.md").read_text()
    assert list(csv.DictReader(open(out / "table.csv")))[0]["vs_reference"] == ""


def test_bad_runs_exit_2_with_a_clear_message(runs, tmp_path, capsys):
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "summary.json").write_text('{"env": "pendulum", "curve": [')
    not_a_summary = tmp_path / "not_a_summary"
    not_a_summary.mkdir()
    (not_a_summary / "summary.json").write_text('{"env": "pendulum"}')
    other_env = tmp_path / "other_env"
    other_env.mkdir()
    summary = json.loads((runs["dcoach"] / "summary.json").read_text())
    (other_env / "summary.json").write_text(json.dumps({**summary, "env": "mountaincar"}))
    (other_env / "curves.csv").write_text((runs["dcoach"] / "curves.csv").read_text())
    cases = [
        ([str(corrupt)], "summary.json is corrupt"),
        ([str(not_a_summary)], "lacks method, arch"),
        ([str(tmp_path / "missing")], "is not a folder"),
        ([str(tmp_path)], "has no summary.json"),
        ([str(runs["dcoach"]), str(other_env)], "different envs (mountaincar, pendulum)"),
    ]
    out = tmp_path / "report"
    for run_dirs, message in cases:
        assert main(["report", *run_dirs, "--out", str(out)]) == 2, run_dirs
        assert message in capsys.readouterr().err, run_dirs
    assert not out.exists()  # nothing written
