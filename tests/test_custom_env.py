"""A custom env as docs/guides/custom-env.md describes it: examples/dot_on_rail.py, run from its own folder."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from studio.core.errors import StudioError
from studio.teachers.mirror import MirrorEnv

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
STUDIO = Path(sys.executable).with_name("studio")


def test_the_documented_simulate_command_runs_from_the_examples_folder(tmp_path):
    """The module and its oracle are found in the working directory (the console script's own
    sys.path does not hold it), and the oracle is a real teacher: far above a random policy."""
    out = tmp_path / "dot"
    command = [
        str(STUDIO),
        "simulate",
        "--env",
        "dot_on_rail:DotOnRail-v0",
        "--oracle",
        "dot_on_rail:oracle",
        "--steps",
        "100",
        "--seeds",
        "1",
        "--eval-every",
        "100",
        "--eval-episodes",
        "1",
        "--out",
        str(out),
        "--quiet",
    ]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    done = subprocess.run(command, cwd=EXAMPLES, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env"] == "dot_on_rail:DotOnRail-v0" and [p["step"] for p in summary["curve"]] == [0, 100]
    assert summary["oracle_return"] > summary["random_return"] + 50  # -17 against -180 on 200-step episodes


def test_a_module_outside_the_working_directory_is_a_clear_error(tmp_path):
    done = subprocess.run(
        [str(STUDIO), "simulate", "--env", "dot_on_rail:DotOnRail-v0", "--steps", "10", "--out", str(tmp_path / "x")],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and "cannot import module 'dot_on_rail'" in done.stderr


@pytest.fixture
def examples_on_path(monkeypatch):
    monkeypatch.chdir(EXAMPLES)
    monkeypatch.syspath_prepend(str(EXAMPLES))  # undone after the test, unlike studio's own insertion


def test_the_example_passes_gymnasiums_checker(examples_on_path):
    import warnings

    from gymnasium.utils.env_checker import check_env

    from studio.envs import make_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(make_env("dot_on_rail:DotOnRail-v0"))


def test_the_mirror_sets_a_custom_env_through_its_set_state(examples_on_path):
    from dot_on_rail import oracle

    mirror = MirrorEnv("dot_on_rail:DotOnRail-v0")
    mirror.set_state([0.5, -0.01])
    np.testing.assert_array_equal(mirror.env.unwrapped.state, [0.5, -0.01])
    assert oracle(mirror.env)[0] == pytest.approx(np.clip(-2.0 * 0.5 + 40.0 * 0.01, -1, 1))


def test_the_mirror_refuses_an_env_whose_observation_is_not_its_state():
    """Pendulum-v1 observes (cos, sin, theta_dot) and stores (theta, theta_dot): refused, not guessed."""
    with pytest.raises(StudioError, match=r"Pendulum-v1.*shape \(3,\).*shape \(2,\).*set_state"):
        MirrorEnv("Pendulum-v1")
    mirror = MirrorEnv("MountainCarContinuous-v0")  # its observation is its state: mirrored as is
    mirror.set_state([-0.5, 0.01])
    np.testing.assert_allclose(mirror.env.unwrapped.state, [-0.5, 0.01])


def test_a_plug_in_env_s_session_gets_an_id_the_catalog_reads(tmp_path):
    """A session of ``module:EnvName-v0`` is named in a session id's characters, so `studio sessions`,
    replay and export find it (the colon once made its folder invisible to the catalog)."""
    from studio.sessions.catalog import SESSION_ID, list_sessions
    from studio.sessions.recorder import new_session_id

    session_id = new_session_id("dot_on_rail:DotOnRail-v0", "dcoach")
    assert SESSION_ID.match(session_id) and "dot_on_rail_DotOnRail-v0-dcoach" in session_id
    folder = tmp_path / session_id
    folder.mkdir()
    (folder / "session.json").write_text(json.dumps({"id": session_id, "env": "dot_on_rail:DotOnRail-v0", "method": "dcoach"}))
    assert session_id in [row["id"] for row in list_sessions(tmp_path)]
