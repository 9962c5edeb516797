"""`studio replay` in a real browser: the recorded frames under a slider, and jumps between corrections."""

import numpy as np
import pytest
from helpers import free_port, record_session, wait_until

from studio.sessions.recorder import read_steps
from studio.ui.replay import ReplayApp, _frame


@pytest.fixture
def recorded(tmp_path):
    return record_session(tmp_path, episode_steps=25, key="ArrowLeft", h=-1.0, before=1.0, hold=0.5, after=1.0)


def test_the_replay_page_scrubs_and_jumps_to_corrections(recorded, browser_context):
    steps = read_steps(recorded)
    app = ReplayApp(recorded, port=free_port())
    try:
        page = browser_context.new_page()
        page.goto(f"http://127.0.0.1:{app.server.get_port()}")
        page.wait_for_selector("text=Replay", timeout=30_000)
        page.wait_for_selector(f"text=of {int(steps['step'][-1])}", timeout=10_000)
        assert page.locator("img").count() >= 2
        first = page.locator("img").first.get_attribute("src")

        # the slider, moved with the keyboard in the page, shows the recorded step
        slider = page.get_by_role("slider").first
        slider.focus()
        for _ in range(5):
            page.keyboard.press("ArrowRight")
        assert wait_until(lambda: app.index == 5, 10), app.index
        np.testing.assert_array_equal(app.input_image.image, _frame(steps["obs"][5]))
        page.wait_for_function(f"document.querySelector('img').src !== {first!r}", timeout=10_000)

        # next correction: the first step the held key corrected, with its source on the page
        page.get_by_role("button", name="next correction").click()
        corrected = np.flatnonzero(steps["h"][:, 0] != 0)
        assert len(corrected) >= 5
        assert wait_until(lambda: app.index == corrected[0], 10)
        page.wait_for_selector("text=keyboard, tab-1", timeout=10_000)
        assert steps["h"][app.index, 0] == -1.0
        page.get_by_role("button", name="Play").click()
        assert wait_until(lambda: app.index > corrected[0] + 5, 10)  # it plays on
        page.close()
    finally:
        app.close()
