"""The orange selector in a real browser: `studio serve --env conveyor` teaches its two stages in turn.
Stage `orange` shows the belt, teaches x across the belt (the height keys do nothing and their buttons
are greyed out); "Next stage" moves on to `pear`, which teaches the height; the session records both."""

import json
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from helpers import free_port, served_page, wait_until

from studio.envs.conveyor import BELT_COLOR, ORANGE_COLOR
from studio.sessions.catalog import read_events, read_metadata
from studio.sessions.recorder import read_steps

READY = "window.__studio && window.__studio.connected && Object.keys(window.__studio.controls.keys).length > 0"
BUTTONS = {"ArrowLeft": "move left", "ArrowRight": "move right", "ArrowDown": "lower", "ArrowUp": "lift"}


def _image_pixels(selector, rgb, tolerance):
    """A page function: how many pixels of the image ``selector`` are within ``tolerance`` of ``rgb``
    (the frames' counterpart of test_studio's curve-pixel count)."""
    r, g, b = rgb
    return f"""() => {{
      const canvas = document.querySelector('{selector}');
      if (!canvas || !canvas.width) return 0;
      const pixels = canvas.getContext('2d').getImageData(0, 0, canvas.width, canvas.height).data;
      let count = 0;
      for (let i = 0; i < pixels.length; i += 4)
        if (Math.abs(pixels[i] - {r}) < {tolerance} && Math.abs(pixels[i + 1] - {g}) < {tolerance}
            && Math.abs(pixels[i + 2] - {b}) < {tolerance}) count++;
      return count;
    }}"""


def _status(api_port):
    return json.loads(urllib.request.urlopen(f"http://127.0.0.1:{api_port}/api/status", timeout=5).read())


def _answers(api_port):
    try:
        return _status(api_port)
    except OSError:
        return None


def _applied(folder, control):
    """The steps that took a press of ``control`` (events.jsonl, flushed at once): [(step, used)]."""
    return [(e["step"], e["used"]) for e in read_events(folder) if e["type"] == "applied" and e["control"] == control]


def _hold(page, key, seconds):
    page.keyboard.down(key)
    time.sleep(seconds)
    page.keyboard.up(key)


def _enabled(page):
    """Which correction buttons can be pressed, by key."""
    return {key: page.get_by_role("button", name=name).is_enabled() for key, name in BUTTONS.items()}


@pytest.mark.timeout(180)  # a server that never starts or never stops fails instead of hanging
def test_the_conveyor_page_teaches_its_stages_in_turn(tmp_path, browser_context):
    sessions, port, api_port = tmp_path / "sessions", free_port(), free_port()
    log = open(tmp_path / "serve.log", "w")
    serve = subprocess.Popen(
        [
            str(Path(sys.executable).with_name("studio")),
            "serve",
            "--env",
            "conveyor",
            "--port",
            str(port),
            "--api-port",
            str(api_port),
            "--sessions",
            str(sessions),
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    page = None
    try:
        assert wait_until(lambda: serve.poll() is None and _answers(api_port) is not None, 60), (tmp_path / "serve.log").read_text()
        status = _status(api_port)
        folder = sessions / status["session"]
        # the real-time default: all of conveyor's stages, the first one running
        assert status["env"] == "conveyor" and status["method"] == "dcoach"
        assert {k: status["stage"][k] for k in ("name", "index", "count", "taught", "held", "next")} == {
            "name": "orange",
            "index": 0,
            "count": 2,
            "taught": [0],
            "held": {"1": -1.0},
            "next": "pear",
        }

        page = browser_context.new_page()
        page_url = served_page(tmp_path / "serve.log")
        assert page_url is not None, (tmp_path / "serve.log").read_text()
        page.goto(page_url)
        page.wait_for_function(READY, timeout=30_000)
        # the belt: dark gray everywhere, and an orange on it within a few seconds
        page.wait_for_function(f"({_image_pixels('#studio-scene', BELT_COLOR, 20)})() > 5000", timeout=10_000)
        page.wait_for_function(f"({_image_pixels('#studio-scene', ORANGE_COLOR, 50)})() > 40", timeout=15_000)
        page.get_by_text("Stage 1 of 2: orange").wait_for(timeout=10_000)
        assert "active keys: \u2190 move left, \u2192 move right. Next: pear." in page.locator("text=active keys").inner_text()
        page.wait_for_function(
            "[...document.querySelectorAll('button')].some(b => b.textContent.includes('lift') && b.disabled)", timeout=10_000
        )
        assert _enabled(page) == {"ArrowLeft": True, "ArrowRight": True, "ArrowDown": False, "ArrowUp": False}
        assert page.get_by_role("button", name="Next stage").is_enabled()
        assert "working line" in page.locator("#studio-guide").text_content()  # the guide says what good looks like here

        # stage orange: the lift key reaches the session but changes nothing; nothing learns
        _hold(page, "ArrowUp", 0.8)
        assert wait_until(lambda: len(_applied(folder, "ArrowUp")) >= 8, 10), _applied(folder, "ArrowUp")
        assert not any(used for _, used in _applied(folder, "ArrowUp"))
        assert wait_until(lambda: _status(api_port)["learner"]["backlog_steps"] == 0, 20)
        assert _status(api_port)["learner"]["policy_updates"] == 0
        # ... while the move-right key corrects every step it is held, and the policy learns from it
        _hold(page, "ArrowRight", 1.0)
        assert wait_until(lambda: len(_applied(folder, "ArrowRight")) >= 12, 10), _applied(folder, "ArrowRight")
        assert all(used for _, used in _applied(folder, "ArrowRight"))
        assert wait_until(lambda: _status(api_port)["learner"]["policy_updates"] >= 12, 20), _status(api_port)["learner"]

        # Next stage: the episode ends and the next one teaches the height
        before_click = _status(api_port)["step"]
        page.get_by_role("button", name="Next stage").click()
        assert wait_until(lambda: _status(api_port)["stage"]["name"] == "pear", 10), _status(api_port)
        switched = _status(api_port)
        assert switched["stage"]["taught"] == [1] and switched["stage"]["next"] is None and switched["error"] is None
        page.get_by_text("Stage 2 of 2: pear").wait_for(timeout=10_000)
        assert "This is the last stage." in page.locator("text=active keys").inner_text()
        page.wait_for_function(
            "[...document.querySelectorAll('button')].some(b => b.textContent.includes('move right') && b.disabled)", timeout=10_000
        )
        assert _enabled(page) == {"ArrowLeft": False, "ArrowRight": False, "ArrowDown": True, "ArrowUp": True}
        assert page.get_by_role("button", name="Next stage").is_disabled()
        right_before = len(_applied(folder, "ArrowRight"))
        _hold(page, "ArrowRight", 0.5)  # no longer taught
        assert wait_until(lambda: len(_applied(folder, "ArrowRight")) >= right_before + 5, 10)
        assert not any(used for _, used in _applied(folder, "ArrowRight")[right_before:])
        updates = _status(api_port)["learner"]["policy_updates"]
        up_before = len(_applied(folder, "ArrowUp"))
        _hold(page, "ArrowUp", 1.0)
        assert wait_until(lambda: len(_applied(folder, "ArrowUp")) >= up_before + 12, 10)
        assert all(used for _, used in _applied(folder, "ArrowUp")[up_before:])
        assert wait_until(lambda: _status(api_port)["learner"]["policy_updates"] >= updates + 12, 20), _status(api_port)["learner"]
        assert _status(api_port)["error"] is None
        assert not page.get_by_text("UI error").count() and not page.get_by_text("Learning stopped").count()
    finally:
        if page is not None:
            page.close()
        serve.send_signal(signal.SIGINT)  # Ctrl-C: the session closes with every step recorded
        try:
            serve.wait(timeout=30)
        finally:
            if serve.poll() is None:
                serve.kill()
                serve.wait()
            log.close()
    assert serve.returncode == 0, (tmp_path / "serve.log").read_text()

    metadata = read_metadata(folder)
    assert metadata["status"] == "complete"
    assert [(s["name"], s["taught"]) for s in metadata["stages"]] == [("orange", [0]), ("pear", [1])]
    start = metadata["stages"][1]["start_step"]  # the last step of stage orange
    assert metadata["stages"][0]["start_step"] == 0 and before_click <= start <= switched["step"]
    steps = read_steps(folder)
    orange = steps["stage"] == "orange"
    assert set(steps["stage"]) == {"orange", "pear"} and orange[0] and not orange[-1]
    assert (steps["step"][orange] <= start).all() and (steps["step"][~orange] > start).all()
    h = steps["h"]
    assert (h[orange][:, 0] == 1).sum() >= 12 and not h[orange][:, 1].any()  # right taught, lift ignored
    assert (h[~orange][:, 1] == 1).sum() >= 12 and not h[~orange][:, 0].any()  # lift taught, right ignored
    np.testing.assert_array_equal(steps["executed_action"][orange][:, 1], -1.0)  # held on the belt
