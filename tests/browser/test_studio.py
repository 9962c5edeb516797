"""The studio in a real browser: frames stream, held keys and buttons correct every step, the
camera stays put, the return curve grows."""

import re
import time

import numpy as np
from helpers import wait_until

from studio.envs import to_uint8
from studio.ui.app import _fit


def _steps_with_feedback(session, since_step):
    return [(step, h.tolist()) for step, h, _ in list(session.learner.received) if step > since_step]


def _caught_up(session, timeout=20.0):
    """Waits until the learner thread has handled every step the control loop has taken so far
    (a loaded machine can leave it a second or more behind)."""
    step = session.step
    assert wait_until(lambda: session.learner.handled_step >= step, timeout), (session.learner.handled_step, step)


def _pixels_of(title, rgb, tolerance):
    """A page function: how many opaque pixels of the curve under the frames titled ``title`` are
    within ``tolerance`` of the colour ``rgb``."""
    r, g, b = rgb
    return f"""() => {{
      const canvas = document.querySelector('#studio-curves canvas[aria-label="{title}"]');
      if (!canvas || !canvas.width) return 0;
      const pixels = canvas.getContext('2d').getImageData(0, 0, canvas.width, canvas.height).data;
      let count = 0;
      for (let i = 0; i < pixels.length; i += 4)
        if (Math.abs(pixels[i] - {r}) < {tolerance} && Math.abs(pixels[i + 1] - {g}) < {tolerance}
            && Math.abs(pixels[i + 2] - {b}) < {tolerance} && pixels[i + 3] > 200) count++;
      return count;
    }}"""


_CANVAS_PIXELS = "Array.from(document.querySelector('#studio-{slot}').getContext('2d').getImageData(0, 0, 64, 64).data)"


def test_the_page_draws_the_networks_own_pixels(make_server, open_page):
    """The input and predicted frames arrive over /ws/frames as raw gray pixels: paused, the page's
    canvases hold exactly the session's last View, and the scene is the env's picture."""
    server = make_server()
    page = open_page(server)
    session = server.session
    assert wait_until(lambda: session.view.predicted is not None and page.evaluate("window.__studio.frames.predicted") > 3, 15)
    for _ in range(5):  # a pause that lands on an episode's first frame has no prediction yet: go on a little
        session.set_running(False)
        assert wait_until(lambda: page.evaluate("window.__studio.step") == session.view.step, 5)
        if session.view.predicted is not None:
            break
        paused_at = session.view.step
        session.set_running(True)
        assert wait_until(lambda: session.view.step > paused_at + 1, 5)
    time.sleep(0.3)  # the scene's JPEG decodes asynchronously
    view = session.view
    assert view.predicted is not None
    for slot, frame in (("input", view.obs), ("predicted", view.predicted)):
        rgba = np.array(page.evaluate(_CANVAS_PIXELS.format(slot=slot)), np.uint8).reshape(64, 64, 4)
        np.testing.assert_array_equal(rgba[..., 0], to_uint8(frame))
        assert (rgba[..., 1] == rgba[..., 0]).all() and (rgba[..., 3] == 255).all()
    expected = _fit(view.scene).astype(np.float64)
    height, width = expected.shape[:2]
    assert page.evaluate("[document.querySelector('#studio-scene').width, document.querySelector('#studio-scene').height]") == [
        width,
        height,
    ]
    scene = np.array(
        page.evaluate(f"Array.from(document.querySelector('#studio-scene').getContext('2d').getImageData(0, 0, {width}, {height}).data)"),
        np.float64,
    ).reshape(height, width, 4)
    assert np.abs(scene[..., :3] - expected).mean() < 4  # JPEG at quality 75


def _camera(server):
    clients = list(server.ui.server.get_clients().values())
    return [tuple(np.round(c.camera.position, 6)) + tuple(np.round(c.camera.wxyz, 6)) for c in clients]


def test_frames_stream_and_a_held_key_corrects_every_step_until_release(make_server, open_page):
    server = make_server()
    page = open_page(server)
    session = server.session
    # the frames change over time
    first = page.evaluate("({...window.__studio.frames})")
    time.sleep(1.5)
    later = page.evaluate("({...window.__studio.frames})")
    assert all(later[slot] > first[slot] + 5 for slot in ("scene", "input", "predicted")), (first, later)
    scene = "document.querySelector('#studio-scene').toDataURL()"
    scene_a = page.evaluate(scene)
    time.sleep(0.3)
    assert page.evaluate(scene) != scene_a  # the pendulum moves
    camera_before = _camera(server)

    # hold ArrowRight for about a second
    page.keyboard.down("ArrowRight")
    assert wait_until(lambda: len(session.channel.held()) == 1, 5)
    pressed_at = session.step
    time.sleep(1.0)
    page.keyboard.up("ArrowRight")
    assert wait_until(lambda: not session.channel.held(), 5)
    released_at = session.step
    time.sleep(0.5)
    _caught_up(session)
    received = _steps_with_feedback(session, pressed_at - 5)
    steps = [step for step, _ in received]
    assert all(h == [1.0] for _, h in received)
    # ~1 s at 20 Hz; the test polls the channel, so pressed_at and released_at may lag by a step or two
    assert 12 <= len(received) <= 25 and len(received) >= released_at - pressed_at - 3, (received, pressed_at, released_at)
    assert steps == list(range(steps[0], steps[-1] + 1))  # every step of the hold, no gap
    assert pressed_at - 3 <= steps[0] <= pressed_at + 1 and released_at - 3 <= steps[-1] <= released_at, (steps, pressed_at, released_at)
    assert not _steps_with_feedback(session, released_at)  # none after release
    assert _camera(server) == camera_before  # the arrow keys did not move viser's camera


def test_the_on_screen_button_holds_too(make_server, open_page):
    server = make_server()
    page = open_page(server)
    session = server.session
    button = page.get_by_role("button", name="torque right")
    box = button.bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.down()
    assert wait_until(lambda: len(session.channel.held()) == 1, 5)
    pressed_at = session.step
    time.sleep(1.0)
    page.mouse.up()
    assert wait_until(lambda: not session.channel.held(), 5)
    released_at = session.step
    time.sleep(0.5)
    _caught_up(session)
    received = _steps_with_feedback(session, pressed_at - 5)
    steps = [step for step, _ in received]
    # a 1 s hold is about 20 steps; under load the release may reach the server later, and the hold must end there
    assert all(h == [1.0] for _, h in received) and 12 <= len(received) <= max(25, released_at - pressed_at + 5), (
        received,
        pressed_at,
        released_at,
    )
    assert steps == list(range(steps[0], steps[-1] + 1))
    assert not _steps_with_feedback(session, released_at)


def test_an_episode_end_adds_a_point_to_the_return_curve(make_server, open_page):
    server = make_server(episode_steps=30)
    page = open_page(server)
    before = len(server.ui.return_plot.data[0])
    assert wait_until(lambda: len(server.session.episodes) >= 1, 10)
    assert wait_until(lambda: len(server.ui.return_plot.data[0]) > before, 5)
    # the page draws it: the return curve below the frames has pixels in the training line's colour
    assert wait_until(lambda: len(server.session.episodes) >= 2, 10)
    page.wait_for_function(
        f"({_pixels_of('Return per episode', (0x1C, 0x7E, 0xD6), 40)})() > 20", timeout=30_000
    )  # the page may draw late on a loaded machine


def test_two_tabs_share_the_session_and_reopening_continues_it(make_server, open_page):
    import json

    server = make_server()
    first, second = open_page(server), open_page(server)
    session = server.session
    counts = [page.evaluate("window.__studio.frames.scene") for page in (first, second)]
    time.sleep(1.0)
    assert all(page.evaluate("window.__studio.frames.scene") > count + 5 for page, count in zip((first, second), counts))
    for page, key in ((first, "ArrowLeft"), (second, "ArrowRight")):
        page.keyboard.down(key)
        time.sleep(0.4)
        page.keyboard.up(key)
        assert wait_until(lambda: not session.channel.held(), 5)
    time.sleep(0.6)  # the recorder flushes events at once, steps within a second
    _caught_up(session)
    events = [json.loads(line) for line in (session.folder / "events.jsonl").read_text().splitlines()]
    applied = [e for e in events if e["type"] == "applied"]
    clients = {e["client"] for e in applied}
    assert len(clients) == 2 and all(c.startswith("browser:tab-") for c in clients)
    assert {tuple(h) for _, h, _ in [(s, h.tolist(), a) for s, h, a in session.learner.received]} == {(-1.0,), (1.0,)}
    tabs = {page.evaluate("window.__studio.tab") for page in (first, second)}
    assert clients == {f"browser:{tab}" for tab in tabs}

    # closing a tab and opening a new one continues the same session
    step_before = session.step
    first.close()
    third = open_page(server)
    assert server.session is session
    assert wait_until(lambda: third.evaluate("window.__studio.frames.scene") > 3, 5)
    assert session.step > step_before
    # the counters line under the frames is plain text from the frames' packets, and it follows the session
    line = third.locator("#studio-status")
    assert wait_until(lambda: "total steps" in line.inner_text(), 5)
    shown = line.inner_text()
    assert wait_until(lambda: line.inner_text() != shown, 5)
    total = int(re.search(r"total steps (\d+)", line.inner_text()).group(1))
    assert session.step - 20 <= total <= session.step, (total, session.step)  # at most a second behind
    assert "policy updates" in line.inner_text() and "total steps" not in server.ui.status.content


def test_a_new_session_with_hg_dagger_makes_a_held_key_drive(make_server, open_page):
    server = make_server()
    page = open_page(server)
    old = server.session
    server.ui.env_dropdown.value = "mountaincar"
    server.ui.method_dropdown.value = "hg_dagger"
    page.get_by_role("button", name="Start new session").click()
    assert wait_until(lambda: server.session is not old and server.session.step > 5, 20)
    session = server.session
    assert session.config.env == "mountaincar" and session.config.method == "hg_dagger"
    assert old.recorder.metadata["status"] == "complete"  # the old session was closed and kept
    page.wait_for_function("window.__studio.controls.method === 'hg_dagger'", timeout=10_000)
    assert "take over" in server.ui.help.content
    page.keyboard.down("ArrowLeft")
    assert wait_until(lambda: len(session.channel.held()) == 1, 5)
    time.sleep(0.6)
    page.keyboard.up("ArrowLeft")
    assert wait_until(lambda: not session.channel.held(), 5)
    _caught_up(session)
    taken = [(step, action) for step, _, action in list(session.learner.received)]
    assert len(taken) >= 8 and all(action is not None and action.tolist() == [-1.0] for _, action in taken)


def test_a_newcomer_sees_the_guide_the_reference_lines_whole_labels_and_the_learned_sign(make_server, open_page):
    """A scripted teacher in the page (it holds the arrow key that pumps the car, read from the true
    velocity) drives mountain car to the flag: the panel says it was done with help; the return curve
    has the expert's line; the y-axis labels have room for "-3,400"."""
    server = make_server(env="mountaincar", method="hg_dagger", episode_steps=400)
    page = open_page(server)
    page.evaluate("localStorage.removeItem('studioGuideSeen')")
    page.reload()
    page.wait_for_function(
        "window.__studio && window.__studio.connected && Object.keys(window.__studio.controls.keys).length > 0", timeout=30_000
    )
    guide = page.locator("#studio-guide")
    assert guide.is_visible() and "How to teach" in guide.inner_text() and "flag" in guide.inner_text()
    page.get_by_role("button", name="Got it").click()
    assert not guide.is_visible()
    page.reload()  # dismissed once, it stays dismissed
    page.wait_for_function("window.__studio && window.__studio.connected", timeout=30_000)
    assert not page.locator("#studio-guide").is_visible()

    session = server.session
    held = None
    deadline = time.monotonic() + 60
    while session.milestones.best is None and time.monotonic() < deadline:
        want = "ArrowRight" if session.state[1] >= 0 else "ArrowLeft"  # pump: push the way the car moves
        if want != held:
            if held is not None:
                page.keyboard.up(held)
            page.keyboard.down(want)
            held = want
        time.sleep(0.03)
    if held is not None:
        page.keyboard.up(held)
    best = session.milestones.best
    assert best is not None and not best.alone and best.text == "reached the flag"
    page.get_by_text("reached the flag with your help").wait_for(timeout=10_000)

    # the reference lines reach the curve under the frames: the expert's dashed green
    # (computed at nice 19 beside the session: give a loaded machine time)
    assert wait_until(lambda: server.ui._references.get(("mountaincar", 400)) is not None, 120)
    page.wait_for_function(f"({_pixels_of('Return per episode', (0x2B, 0x8A, 0x3E), 30)})() > 10", timeout=15_000)
    # the y axis leaves room for the widest return label (uPlot's default 50 px cut the minus sign off)
    room = page.evaluate("""() => {
      const plot = [...document.querySelectorAll('.uplot')].find(p => p.querySelector('.u-title').textContent.startsWith('Return'));
      const left = parseFloat(plot.querySelector('.u-over').style.left);
      const context = document.createElement('canvas').getContext('2d');
      context.font = '12px system-ui, -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, "Noto Sans", sans-serif';
      return [left, context.measureText('-3,400').width];
    }""")
    assert room[0] >= room[1] + 15, room  # the label, its 5 px gap and 10 px tick
