"""`studio sweep` and `studio report SWEEP_DIR`: the same runs as simulate, on either backend;
resumable after a kill; bad specs refused at their TOML path; one sweep per folder."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from studio.cli import main
from studio.core.config import CurriculumConfig
from studio.sweep import LOCK_FILE, RUN_FILE, SweepLock, load_spec, parse_spec, plan

# 120 steps in 40-step episodes: the world model trains (10 iterations), evaluations at 0, 60, 120
BASE = """
[base]
steps = 120
eval_every = 60
eval_episodes = 1
episode_steps = 40
world_model.updates_per_step = 0.5
"""
TINY = (
    BASE
    + """
[grid]
method = ["dcoach", "dagger"]
seeds = 2
"""
)


def write_spec(folder, text, name="spec.toml"):
    path = folder / name
    path.write_text(text)
    return path


def summaries(out):
    return {run.name: json.loads((run / "summary.json").read_text()) for run in sorted((out / "runs").iterdir())}


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    """The tiny sweep (2 configurations x 2 seeds) with the local backend, 2 workers."""
    root = tmp_path_factory.mktemp("sweep")
    spec, out = write_spec(root, TINY), root / "local"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    return spec, out


def test_local_sweep_writes_simulate_outputs_per_run(local_sweep):
    spec, out = local_sweep
    runs = plan(load_spec(spec))
    assert len(runs) == 4 and len({run.name for run in runs}) == 4
    assert [run.seed for run in runs] == [0, 0, 1, 1]  # seed by seed
    for run in runs:
        folder = out / "runs" / run.name
        for name in ("summary.json", "curves.csv", "curves.png", "predictions.png", RUN_FILE):
            assert (folder / name).is_file(), (run.name, name)
        summary = json.loads((folder / "summary.json").read_text())
        assert summary["seeds"] == [run.seed] and summary["method"] == run.config.method
        assert [p["step"] for p in summary["curve"]] == [0, 60, 120]
    assert not (out / LOCK_FILE).exists()  # released
    sweep = json.loads((out / "sweep.json").read_text())
    assert [c["method"] for c in sweep["configurations"]] == ["dcoach", "dagger"]


def test_a_sweep_run_is_the_simulate_run_of_its_seed(local_sweep, tmp_path):
    """The same settings given to `studio simulate` as flags: the same config, bit-identical curve."""
    _, out = local_sweep
    sim = tmp_path / "sim"
    assert (
        main(
            [
                "simulate",
                "--env",
                "pendulum",
                "--method",
                "dagger",
                "--steps",
                "120",
                "--eval-every",
                "60",
                "--eval-episodes",
                "1",
                "--episode-steps",
                "40",
                "--wm-updates-per-step",
                "0.5",
                "--seeds",
                "1",
                "--first-seed",
                "1",
                "--out",
                str(sim),
                "--quiet",
            ]
        )
        == 0
    )
    expected = json.loads((sim / "summary.json").read_text())
    [name] = [n for n in summaries(out) if n.startswith("pendulum-dagger-full-s1-")]
    got = summaries(out)[name]
    assert got["config"] == expected["config"]
    assert got["curve"] == expected["curve"]
    assert got["feedback_steps_mean"] == expected["feedback_steps_mean"]
    assert (out / "runs" / name / "curves.csv").read_text() == (sim / "curves.csv").read_text()


def test_ray_backend_gives_the_local_backend_curves(local_sweep, tmp_path):
    pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[ray]')")
    spec, local = local_sweep
    out = tmp_path / "ray"
    assert main(["sweep", str(spec), "--out", str(out), "--backend", "ray", "--workers", "2", "--quiet"]) == 0
    a, b = summaries(local), summaries(out)
    assert sorted(a) == sorted(b)
    for name in a:
        assert a[name]["curve"] == b[name]["curve"], name
        assert a[name]["feedback_steps_mean"] == b[name]["feedback_steps_mean"], name
        assert (local / "runs" / name / "curves.csv").read_text() == (out / "runs" / name / "curves.csv").read_text()


def _start(spec, out):
    """The sweep in its own process group, so that a kill takes its workers too."""
    code = "import sys; from studio.cli import main; c = main(sys.argv[1:]); print('RAY_IMPORTED', 'ray' in sys.modules); sys.exit(c)"
    return subprocess.Popen(
        [sys.executable, "-c", code, "sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _finished(out):
    runs = out / "runs"
    return sorted(p.parent.name for p in runs.glob(f"*/{RUN_FILE}")) if runs.exists() else []


def _wait_for(out, count, process, timeout=240):
    deadline = time.monotonic() + timeout
    while len(_finished(out)) < count:
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "the sweep made no progress"
        time.sleep(0.05)


def test_a_killed_sweep_continues_without_redoing_finished_runs(tmp_path):
    spec, out = write_spec(tmp_path, BASE + '[grid]\nmethod = ["dcoach"]\nseeds = 4\n'), tmp_path / "out"

    first = _start(spec, out)  # lost outright: SIGKILL to the driver and its workers
    _wait_for(out, 1, first)
    os.killpg(first.pid, signal.SIGKILL)
    first.wait(timeout=30)
    done = _finished(out)
    assert 1 <= len(done) < 4
    stamps = {name: (out / "runs" / name / RUN_FILE).stat().st_mtime_ns for name in done}

    second = _start(spec, out)  # stopped cleanly: SIGTERM to the driver alone
    _wait_for(out, len(done) + 1, second)
    second.send_signal(signal.SIGTERM)
    _, err = second.communicate(timeout=60)
    assert second.returncode == 130, err
    assert "took over a stale sweep.lock" in err and "run the same command again to continue" in err
    done = _finished(out)
    assert len(done) < 4, "the sweep ended before it was stopped: make its runs longer"
    stamps.update({name: (out / "runs" / name / RUN_FILE).stat().st_mtime_ns for name in done if name not in stamps})

    third = _start(spec, out)
    stdout, err = third.communicate(timeout=300)
    assert third.returncode == 0, err
    line = json.loads(next(text for text in stdout.splitlines() if text.startswith("{")))
    assert line["already_finished"] == len(done) and line["finished"] == 4 - len(done) and line["failed"] == 0
    assert "RAY_IMPORTED False" in stdout  # the local backend never imports ray
    assert len(_finished(out)) == 4
    for name, stamp in stamps.items():  # never redone
        assert (out / "runs" / name / RUN_FILE).stat().st_mtime_ns == stamp, name
    assert not list((out / "runs").glob(".partial-*")) and not (out / LOCK_FILE).exists()


@pytest.mark.parametrize(
    "grid, where",
    [
        ('method = ["dcoach"]\nteacher.eror_prob = [0.1]\nseeds = 1', "grid.teacher.eror_prob"),
        ('teacher.error_prob = [0, "high"]\nseeds = 1', "grid.teacher.error_prob"),
        ("teacher.error_prob = [0, 2]\nseeds = 1", "grid.teacher.error_prob"),
        ("method = []\nseeds = 1", "grid.method"),
        ('method = "dcoach"\nseeds = 1', "grid.method"),
        ('method = ["dcoach"]', "grid.seeds"),
        ("seeds = 0", "grid.seeds"),
        ("seeds = [1, 1]", "grid.seeds"),
        ('arch = ["full", "lstm"]\nseeds = 1', "grid.arch"),
        ('env = ["pendulum", "nosuchenv"]\nseeds = 1', "grid.env"),
        ("steps = [10]\nseeds = 1", "grid.steps"),  # also in [base]
        ("workers = [2]\nseeds = 1", "grid.workers"),
        ("world_model = [1]\nseeds = 1", "grid.world_model"),
    ],
)
def test_bad_grid_exits_2_naming_the_toml_path(tmp_path, capsys, grid, where):
    spec, out = write_spec(tmp_path, BASE + "\n[grid]\n" + grid + "\n"), tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{spec}: {where}" in err, err
    assert not out.exists()  # refused before anything ran


@pytest.mark.parametrize(
    "text, where",
    [
        ("[base]\nstep = 10\n[grid]\nseeds = 1\n", "base.step"),
        ("[base]\nsteps = 0\n[grid]\nseeds = 1\n", "base.steps"),
        ("[base]\nsteps = 1.5\n[grid]\nseeds = 1\n", "base.steps"),
        ("[base]\nseeds = 3\n[grid]\nseeds = 1\n", "base.seeds"),
        ("[base]\nteacher.alpha = [0.5]\n[grid]\nseeds = 1\n", "base.teacher.alpha"),
        ("[base]\nsteps = 10\n", "grid: missing"),
        ("[base]\nsteps = 10\n[grid]\n", "grid: empty"),
        ("[bsae]\nsteps = 10\n[grid]\nseeds = 1\n", "bsae: unknown table"),
        ("[base\nsteps = 10\n", "not valid TOML"),
    ],
)
def test_bad_spec_exits_2_naming_the_toml_path(tmp_path, capsys, text, where):
    spec = write_spec(tmp_path, text)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert f"{spec}: {where}" in err, err


def test_spec_values_take_the_config_types_and_task_defaults(tmp_path):
    spec = load_spec(
        write_spec(
            tmp_path, BASE + '[grid]\nenv = ["pendulum", "mountaincar"]\nteacher.error_prob = [0, 0.2]\narch = ["mless"]\nseeds = [3]\n'
        )
    )
    runs = plan(spec)
    assert len(runs) == 4 and {run.seed for run in runs} == {3}
    configs = [run.config for run in runs]
    assert all(c.model.arch == "mless" and c.workers == 1 for c in configs)
    assert [c.teacher.error_prob for c in configs] == [0.0, 0.2, 0.0, 0.2]  # 0 read as 0.0: one run, one hash
    assert isinstance(configs[0].teacher.error_prob, float)
    assert {c.env: c.teacher.decay for c in configs} == {"pendulum": 3e-4, "mountaincar": 7e-4}  # each env's defaults
    # the same setting written as 0 or 0.0 is the same run
    again = plan(
        load_spec(
            write_spec(
                tmp_path,
                BASE + '[grid]\nenv = ["pendulum", "mountaincar"]\nteacher.error_prob = [0.0, 0.2]\narch = ["mless"]\nseeds = [3]\n',
                "b.toml",
            )
        )
    )
    assert [r.name for r in again] == [r.name for r in runs]


def test_a_second_sweep_over_a_folder_refuses(tmp_path, capsys):
    spec, out = write_spec(tmp_path, TINY), tmp_path / "out"
    out.mkdir()
    with SweepLock(out):
        assert main(["sweep", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "another sweep is running over" in err and f"pid {os.getpid()}" in err
    assert not (out / "runs").exists()


def test_a_stale_lock_is_taken_over(tmp_path):
    (tmp_path / LOCK_FILE).write_text(json.dumps({"pid": 2**22 + 12345, "host": "gone", "started": "then"}))
    with SweepLock(tmp_path) as lock:
        assert lock.stale["pid"] == 2**22 + 12345
        assert json.loads((tmp_path / LOCK_FILE).read_text())["pid"] == os.getpid()
    assert not (tmp_path / LOCK_FILE).exists()
    with SweepLock(tmp_path) as lock:  # a released lock leaves nothing stale
        assert lock.stale is None


def test_report_of_a_sweep_writes_plot_and_table_without_torch(local_sweep):
    _, out = local_sweep
    code = (
        "import sys; from studio.cli import main; c = main(['report', sys.argv[1]]); "
        "assert 'torch' not in sys.modules, 'report imported torch'; sys.exit(c)"
    )
    result = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    report = out / "report"
    assert (report / "curves_pendulum.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = json.loads((report / "report.json").read_text())["rows"]
    assert [(r["method"], r["seeds"]) for r in rows] == [("dcoach", 2), ("dagger", 2)]
    by_run = summaries(out)
    for row in rows:
        finals = [s["curve"][-1]["normalized_mean"] for s in by_run.values() if s["method"] == row["method"]]
        assert abs(row["final_normalized_mean"] - sum(finals) / 2) < 1e-12
        assert row["final_normalized_min"] == min(finals) and row["final_normalized_max"] == max(finals)
        assert min(finals) <= row["final_normalized_ci_low"] <= row["final_normalized_ci_high"] <= max(finals)
    assert rows[1]["vs_reference"] == 1.0 and rows[0]["vs_reference"] is not None  # dagger / full is the reference
    table = (report / "table.md").read_text()
    assert "## pendulum" in table and "95 % interval" in table and "| dcoach / full | 2 |" in table
    assert "Fig. 4" in table  # the paper's findings for pendulum, Full


def test_report_of_a_sweep_in_progress_counts_its_seeds(local_sweep, tmp_path):
    import shutil

    _, done = local_sweep
    out = tmp_path / "partial"
    shutil.copytree(done, out, ignore=shutil.ignore_patterns("report"))
    [gone] = [p for p in (out / "runs").iterdir() if p.name.startswith("pendulum-dcoach-full-s1-")]
    shutil.rmtree(gone)
    assert main(["report", str(out), "--out", str(tmp_path / "r")]) == 0
    rows = json.loads((tmp_path / "r" / "report.json").read_text())["rows"]
    assert [(r["method"], r["seeds"], r["seeds_planned"]) for r in rows] == [("dcoach", 1, 2), ("dagger", 2, 2)]
    assert "| dcoach / full | 1 of 2 |" in (tmp_path / "r" / "table.md").read_text()


def dying_oracle(env):
    """The pendulum's oracle in the driver (which checks it); in a worker, the worker dies at once."""
    import multiprocessing

    if multiprocessing.parent_process() is not None:
        os._exit(3)
    return [0.0]


def test_a_lost_worker_fails_its_run_and_the_rest_go_on(tmp_path, capsys):
    spec = write_spec(tmp_path, BASE + '[grid]\noracle = ["test_sweep:dying_oracle", "pendulum"]\nseeds = 1\n')
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "its worker process died" in err and "the same command runs them again" in err
    [failed] = list((out / "failures").glob("*.txt"))
    assert len(_finished(out)) == 1 and failed.stem not in _finished(out)
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"]) == 1  # retried, not skipped
    assert '"already_finished": 1' in capsys.readouterr().out


def test_dry_run_lists_the_runs_and_runs_nothing(tmp_path, capsys):
    spec, out = write_spec(tmp_path, TINY), tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 4 and all("  to run  seed " in line for line in lines)
    assert not out.exists()


# -- stages (a curriculum, `studio simulate --stages`) ------------------------------------------

ROOT = Path(__file__).resolve().parents[1]
# two 40-step stages in 40-step episodes: evaluations at 0, 40 (the switch) and 80
STAGED_BASE = """
[base]
env = "conveyor"
stages = "orange:40,pear:40"
eval_every = 40
eval_episodes = 1
episode_steps = 40
world_model.updates_per_step = 0.5
"""


def test_a_spec_with_stages_parses_and_the_stages_reach_the_config(tmp_path):
    runs = plan(load_spec(write_spec(tmp_path, STAGED_BASE + '[grid]\ncurriculum.world_model = ["carry", "reset"]\nseeds = 1\n')))
    assert [run.point for run in runs] == [{"curriculum.world_model": "carry"}, {"curriculum.world_model": "reset"}]
    for run, world_model in zip(runs, ("carry", "reset")):
        assert run.config.curriculum == CurriculumConfig(stages=(("orange", 40), ("pear", 40)), world_model=world_model)
        assert run.config.steps == 80  # the stages' sum, as simulate takes it
        assert run.config.to_dict()["curriculum"]["world_model"] == world_model  # in the hashed dict
    assert len({run.name for run in runs}) == 2
    # stages in [grid] (with the spaces simulate's --stages allows), their options in [base]
    crossed = plan(
        load_spec(
            write_spec(
                tmp_path,
                STAGED_BASE.replace('stages = "orange:40,pear:40"', 'curriculum.world_model = "reset"\ncurriculum.keep = "learning"')
                + '[grid]\nstages = ["orange:40, pear:40", "orange:80"]\nseeds = [2]\n',
                "crossed.toml",
            )
        )
    )
    assert [run.config.curriculum.stages for run in crossed] == [(("orange", 40), ("pear", 40)), (("orange", 80),)]
    assert {(run.config.curriculum.keep, run.config.curriculum.world_model, run.config.steps) for run in crossed} == {
        ("learning", "reset", 80)
    }
    assert crossed[0].point == {"curriculum.stages": "orange:40,pear:40"}  # one spelling: one run, one name
    same = plan(load_spec(write_spec(tmp_path, STAGED_BASE + '[grid]\ncurriculum.world_model = ["reset"]\nseeds = [2]\n', "same.toml")))
    assert same[0].config == dataclasses.replace(
        crossed[0].config, curriculum=dataclasses.replace(crossed[0].config.curriculum, keep="frozen")
    )


@pytest.mark.parametrize(
    "base, grid, where, says",
    [
        ('stages = "orange:40,pear"', "seeds = 1", "base.stages", "'pear' in 'orange:40,pear' has no steps"),
        ('stages = "orange:0"', "seeds = 1", "base.stages", "a whole number >= 1, got '0'"),
        ('stages = "orange:40,orange:40"', "seeds = 1", "base.stages", "names the stage 'orange' twice"),
        ('stages = ["orange:40"]', "seeds = 1", "base.stages", "expected the stages as a string"),
        ("stages = 40", "seeds = 1", "base.stages", "expected the stages as a string"),
        ('stages = "orange:40"', 'stages = ["orange:40", "apple:40"]\nseeds = 1', "grid.stages", "set it in one place"),
        (
            "",
            'stages = ["orange:40", "apple:40"]\nseeds = 1',
            "grid.stages[1]",
            "unknown stage 'apple': conveyor's stages are orange, pear",
        ),
        ("", 'stages = ["orange:40", 40]\nseeds = 1', "grid.stages[1]", "expected the stages as a string"),
        ('env = "pendulum"\nstages = "orange:40"', "seeds = 1", "base.stages", "pendulum declares no stages"),
        ('stages = "orange:40,pear:40"\nsteps = 100', "seeds = 1", "base.steps", "add up to 80: leave steps out"),
        (
            "steps = 40",
            'stages = ["orange:40", "orange:20,pear:20", "orange:60"]\nseeds = 1',
            "base.steps",
            "(grid.stages[2]) add up to 60",
        ),
        ('curriculum.world_model = "reset"', "seeds = 1", "base.curriculum.world_model", "give the stages too"),
        ('stages = "orange:40"\ncurriculum.world_model = "keep"', "seeds = 1", "base.curriculum.world_model", "choose one of carry, reset"),
        ('stages = "orange:40"', 'curriculum.keep = ["frozen", "thawed"]\nseeds = 1', "grid.curriculum.keep", "(item 2 of the list)"),
        ('stages = "orange:40"\ncurriculum.stage = "x"', "seeds = 1", "base.curriculum.stage", "CurriculumConfig has head_start, keep"),
    ],
)
def test_bad_stages_exit_2_naming_the_toml_path(tmp_path, capsys, base, grid, where, says):
    text = "[base]\n" + ('env = "conveyor"\n' if "env =" not in base else "") + base + "\n[grid]\n" + grid + "\n"
    spec, out = write_spec(tmp_path, text), tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert f"{spec}: {where}: " in err and says in err, err
    assert not out.exists()


def test_a_sweep_with_stages_runs_and_resumes(tmp_path, capsys):
    spec = write_spec(tmp_path, STAGED_BASE + '[grid]\narch = ["full", "mless"]\nseeds = 1\n')
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    done = summaries(out)
    assert len(done) == 2
    for summary in done.values():
        assert summary["config"]["curriculum"]["stages"] == [["orange", 40], ["pear", 40]] and summary["steps"] == 80
        assert [(s["name"], s["start_step"], s["end"]["step"]) for s in summary["stages"]] == [("orange", 0, 40), ("pear", 40, 80)]
        assert [p["stage"] for p in summary["curve"]] == ["orange", "orange", "pear"]
    capsys.readouterr()
    stamps = {name: (out / "runs" / name / RUN_FILE).stat().st_mtime_ns for name in done}
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 0  # all finished: nothing redone
    assert json.loads(capsys.readouterr().out.splitlines()[0])["already_finished"] == 2
    mless = next(name for name in done if "-mless-" in name)
    (out / "runs" / mless / RUN_FILE).unlink()  # cut off before it finished
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 0
    line = json.loads(capsys.readouterr().out.splitlines()[0])
    assert (line["already_finished"], line["finished"]) == (1, 1)
    assert sorted(_finished(out)) == sorted(done)
    for name in done:
        changed = (out / "runs" / name / RUN_FILE).stat().st_mtime_ns != stamps[name]
        assert changed == (name == mless), name
    assert summaries(out)[mless]["curve"] == done[mless]["curve"]  # redone from the start: the same run


@pytest.mark.parametrize("sweep", ["table1", "bdcoach_pendulum", "late_pendulum"])
def test_runs_without_stages_keep_their_recorded_names(sweep):
    """The committed sweeps' run names, from their committed specs: the settings added since (stages;
    the rest, which the specs pin off) changed no hash, so a resumed sweep redoes no finished run."""
    recorded = json.loads((ROOT / "benchmarks" / "results" / sweep / "sweep.json").read_text())
    names = sorted(run["name"] for c in recorded["configurations"] for run in c["runs"])
    spec = parse_spec((ROOT / recorded["spec"]).read_text(), Path(recorded["spec"]))
    assert sorted(run.name for run in plan(spec)) == names
    assert all(run.config.curriculum is None and "curriculum" not in run.config.to_dict() for run in plan(spec))
