"""`studio check`: the figures and the warnings, on the custom-env example (a task that teaches) and on
toy envs made to fail each check (a static frame, an oracle that acts at random, a tiny dot, endless
episodes)."""

import json
import re
import sys
from pathlib import Path

import pytest
from helpers import run_cli

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TOY_MODULE = "studio_check_toy"
TOY = '''
"""Toy envs for tests/test_check.py: a 64x64 grey picture, a state that random-walks with the action."""
import gymnasium as gym
import numpy as np


class Toy(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, render_mode=None, dot=0):
        self.render_mode, self.dot = render_mode, dot
        self.action_space = gym.spaces.Box(-2.0, 2.0, shape=(1,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(1,), dtype=np.float64)
        self.state = np.zeros(1)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = np.zeros(1)
        return self.state.copy(), {}

    def step(self, action):
        self.state = np.clip(self.state + 0.025 * float(np.asarray(action).ravel()[0]), -1.0, 1.0)
        return self.state.copy(), -abs(float(self.state[0])), False, False, {}

    def render(self):
        frame = np.full((64, 64, 3), 200, np.uint8)
        if self.dot:  # a dot of dot x dot pixels that moves with the state; without one the picture never changes
            x = int(round(30 + 28 * float(self.state[0])))
            frame[30:30 + self.dot, x:x + self.dot] = 0
        return frame


RNG = np.random.default_rng(1)


def random_oracle(env):
    """No teacher at all: a random action."""
    return RNG.uniform(-2.0, 2.0, 1).astype(np.float32)


def good_oracle(env):
    return np.array([-40.0 * env.unwrapped.state[0]], np.float32).clip(-2, 2)


gym.register("Static-v0", entry_point=Toy, max_episode_steps=50)
gym.register("SmallDot-v0", entry_point=Toy, kwargs={"dot": 2}, max_episode_steps=50)
gym.register("Endless-v0", entry_point=Toy, kwargs={"dot": 24}, max_episode_steps=10**9)
'''


@pytest.fixture(scope="module")
def toy_folder(tmp_path_factory):
    """A folder holding the toy module (imported once: importing it registers the envs)."""
    folder = tmp_path_factory.mktemp("toy")
    (folder / f"{TOY_MODULE}.py").write_text(TOY)
    yield folder
    sys.modules.pop(TOY_MODULE, None)


@pytest.fixture
def toy(toy_folder, monkeypatch):
    """The toy module's folder as the working directory (studio finds user modules there)."""
    monkeypatch.chdir(toy_folder)
    monkeypatch.syspath_prepend(str(toy_folder))


@pytest.fixture
def examples(monkeypatch):
    monkeypatch.chdir(EXAMPLES)
    monkeypatch.syspath_prepend(str(EXAMPLES))


def check(*args, json_out: Path | None = None):
    done = run_cli("check", *args, *(["--json", json_out] if json_out is not None else []))
    assert done.returncode == 0, done.stderr
    return done.stdout, json.loads(json_out.read_text()) if json_out is not None else None


def test_the_example_env_passes_and_every_figure_is_printed(examples, tmp_path):
    out, report = check(
        "--env",
        "dot_on_rail:DotOnRail-v0",
        "--oracle",
        "dot_on_rail:oracle",
        "--episodes",
        "3",
        "--seconds",
        "20",
        "--world-model-seconds",
        "0",
        json_out=tmp_path / "check.json",
    )
    for figure in (
        "env units [-1, 1]",
        "keys",
        "length (min-max)",
        "200 (200-200)",
        "ended by env / limit",
        "return",
        "frame change a step",
        "pixels moving a step",
        "pixels ever changed",
        "a step (env + frame)",
    ):
        assert figure in out, figure
    assert "no warnings" in out and report["warnings"] == []
    assert report["random"]["episodes"] == report["oracle"]["episodes"] == 3
    assert report["oracle"]["return_mean"] > report["random"]["return_mean"] + 50
    assert report["random"]["truncated"] == 3 and report["random"]["length_mean"] == 200
    assert 0 < report["random"]["mean_change"] and 0 < report["random"]["ever_changed"] < 1
    assert report["world_model"] is None


def test_a_static_frame_and_a_random_oracle_are_both_warned_about(toy, tmp_path):
    out, report = check(
        "--env",
        f"{TOY_MODULE}:Static-v0",
        "--oracle",
        f"{TOY_MODULE}:random_oracle",
        "--episodes",
        "6",
        "--seconds",
        "20",
        "--world-model-seconds",
        "0",
        json_out=tmp_path / "check.json",
    )
    warnings = report["warnings"]
    assert any(w.startswith("the frame hardly changes") for w in warnings), warnings
    assert any(w.startswith("the oracle is no better than random: check it") for w in warnings), warnings
    assert report["random"]["mean_change"] == 0 and report["random"]["ever_changed"] == 0
    assert "env units [-2, 2]" in out and "warnings:" in out and "the oracle is no better than random" in out
    # the same env with a real teacher: only the frame is warned about
    _, report = check(
        "--env",
        f"{TOY_MODULE}:Static-v0",
        "--oracle",
        f"{TOY_MODULE}:good_oracle",
        "--episodes",
        "6",
        "--seconds",
        "20",
        "--world-model-seconds",
        "0",
        json_out=tmp_path / "good.json",
    )
    assert [w.split(":")[0] for w in report["warnings"]] == ["the frame hardly changes"]


def test_a_tiny_dot_is_too_small_and_endless_episodes_need_a_limit(toy, tmp_path):
    out, report = check(
        "--env",
        f"{TOY_MODULE}:SmallDot-v0",
        "--episodes",
        "4",
        "--seconds",
        "20",
        "--world-model-seconds",
        "0",
        json_out=tmp_path / "dot.json",
    )
    assert [w.split(":")[0] for w in report["warnings"]] == ["what moves covers under 24 pixels of 64x64"], report["warnings"]
    assert "crop or zoom the frame" in out and "no oracle: pass --oracle" in out and report["oracle"] is None
    _, report = check(
        "--env", f"{TOY_MODULE}:Endless-v0", "--seconds", "1", "--world-model-seconds", "0", json_out=tmp_path / "endless.json"
    )
    assert report["random"]["episodes"] == 0 and report["random"]["unfinished_steps"] > 100
    assert any(w.startswith("episodes never end within") and "--episode-steps" in w for w in report["warnings"]), report["warnings"]
    _, report = check(
        "--env",
        f"{TOY_MODULE}:Endless-v0",
        "--episode-steps",
        "30",
        "--episodes",
        "2",
        "--seconds",
        "5",
        "--world-model-seconds",
        "0",
        json_out=tmp_path / "limited.json",
    )
    assert report["random"]["length_mean"] == 30 and report["episode_limit"] == 30
    assert report["warnings"] == []


def test_the_world_model_fit_is_compared_with_copying_the_frame(examples, tmp_path):
    out, report = check(
        "--env",
        "dot_on_rail:DotOnRail-v0",
        "--episodes",
        "3",
        "--seconds",
        "10",
        "--world-model-seconds",
        "2",
        json_out=tmp_path / "check.json",
    )
    fit = report["world_model"]
    assert fit["iterations"] >= 1 and fit["frames"] == 3 * 201
    assert fit["wm_eval_loss"] > 0 and fit["copy_eval_loss"] > 0 and fit["eval_frames"] == 2 * 200
    assert "world model:" in out and "copying the frame" in out


@pytest.mark.parametrize(
    "args, message",
    [
        (["--env", "NoSuchEnv-v0"], "unknown env 'NoSuchEnv-v0'"),
        (["--env", "pendulum", "--oracle", "nosuchmodule:f"], "cannot import module 'nosuchmodule'"),
        (["--env", "pendulum", "--oracle", "studio.teachers.oracles:no_such_function"], "has no function"),
        (["--env", "pendulum", "--episodes", "0"], "--episodes must be >= 1"),
    ],
)
def test_a_bad_env_or_oracle_is_a_one_line_error(args, message):
    done = run_cli("check", *args)
    assert done.returncode == 2 and done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("studio: error: ") and message in lines[0], done.stderr


def test_the_help_says_what_it_checks():
    done = run_cli("check", "--help")
    assert done.returncode == 0
    text = " ".join(done.stdout.split())
    for what in (
        "random episodes",
        "oracle",
        "frame changes",
        "did not train on",
        "copying the frame",
        "--world-model-seconds",
        "--episode-steps",
        "warns",
    ):
        assert what in text, what


def test_a_crop_is_suggested_around_what_moves_and_the_cropped_frame_shows_it_larger(toy, tmp_path):
    """The small dot moves along one band of the picture: check names the frame option that keeps that
    band, and the env seen through it has more of its pixels moving each step."""
    common = ("--episodes", "3", "--seconds", "20", "--world-model-seconds", "0")
    _, report = check("--env", f"{TOY_MODULE}:SmallDot-v0", *common, json_out=tmp_path / "dot.json")
    [warning] = report["warnings"]
    suggested = re.search(r"--env '([^']+)'", warning)
    assert suggested is not None and "@crop=" in suggested.group(1), warning
    env = suggested.group(1)
    left, top, right, bottom = (float(v) for v in env.split("@crop=")[1].split(","))
    assert top <= 30 / 64 and bottom >= 32 / 64 and (bottom - top) < 0.5, env  # the dot's band, with a margin
    _, cropped = check("--env", env, *common, json_out=tmp_path / "cropped.json")
    assert cropped["env"] == env
    assert cropped["random"]["moving_pixels"] > 2 * report["random"]["moving_pixels"]


@pytest.mark.parametrize(
    "env, message",
    [
        ("pendulum@zoom=2", "unknown frame option 'zoom=2'"),
        ("pendulum@crop=0,0,1", "four numbers are needed"),
        ("pendulum@crop=0.6,0,0.4,1", "the window must lie inside the picture"),
    ],
)
def test_a_bad_frame_option_is_a_one_line_error(env, message):
    done = run_cli("check", "--env", env, "--seconds", "1", "--world-model-seconds", "0")
    assert done.returncode == 2 and message in done.stderr and "Traceback" not in done.stderr, done.stderr
