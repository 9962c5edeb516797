"""`studio replay`: a recorded session in the browser, to scrub through.

The page shows the step under the slider: the network's 64x64 input and the world model's
predicted next frame (as recorded), what the agent did and the feedback it got (which key, from
whom); below, the feedback timeline of the whole session (h per action dimension, the executed
action, a marker at the slider's step) and the return per episode. Play runs it at the recorded
rate; "next / previous correction" jump between the steps that were corrected.
Works on any session folder, crashed ones included (as far as they were recorded).

It is the two data flows read back afterwards: the steps' records (``studio.runtime.record.StepRecord``,
written by either session clock) stand in for the live View, and the ``h`` / ``teacher_action``
columns for the key presses that reached the learner. No learning code here.
"""

from __future__ import annotations

import contextlib
import io
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from studio.api.access import Doors
from studio.core.errors import StudioError
from studio.envs import to_uint8
from studio.sessions.catalog import effective_status, read_episode_rows, read_events, read_metadata, withdrawn_steps
from studio.sessions.recorder import read_steps
from studio.ui.gate import viser_server
from studio.ui.plots import NOT_TIME, uplot_scales

SIDE = 256  # pixels of each frame on the page (nearest-neighbour: the network's own pixels)
PALETTE = ("#1c7ed6", "#e8590c", "#2f9e44")


def _frame(frame: np.ndarray) -> np.ndarray:
    gray = np.asarray(frame)
    if gray.dtype != np.uint8:
        gray = to_uint8(gray)
    if gray.shape[:2] != (64, 64):
        gray = np.zeros((64, 64), np.uint8)  # predictions were not recorded
    return cv2.resize(np.repeat(gray[:, :, None], 3, axis=2), (SIDE, SIDE), interpolation=cv2.INTER_NEAREST)


class ReplayApp:
    """A viser server replaying one session folder.

    Args:
        folder: the session folder.
        host, port: where viser listens.
    """

    def __init__(self, folder: Path, *, host: str = "127.0.0.1", port: int = 8080) -> None:
        self.folder = Path(folder)
        self.metadata = read_metadata(self.folder)
        self.steps = read_steps(self.folder)
        if not self.steps:
            raise StudioError(f"{self.folder}: no recorded steps to replay")
        self.count = len(self.steps["step"])
        self.hz = float(self.metadata.get("config", {}).get("hz", 20.0) or 20.0)
        self.corrected = np.flatnonzero(np.any(self.steps["h"] != 0, axis=1) | np.any(np.isfinite(self.steps["teacher_action"]), axis=1))
        # the steps an undo took back: still recorded, shown apart, no longer what the agent learned from
        self.withdrawn = np.isin(self.steps["step"], sorted(withdrawn_steps(read_events(self.folder))))
        with contextlib.redirect_stdout(io.StringIO()):
            # Host and Origin checked (studio.ui.gate); no page secret: a replay has no API to press keys into
            self.server = viser_server(host=host, port=port, doors=Doors.for_server(host=host, page_port=port, page_secret=False))
        self.server.gui.configure_theme(control_width="large", show_share_button=False, show_logo=False)
        self._playing = threading.Event()
        self._stop = threading.Event()
        self._build()
        self.show(0)
        self._thread = threading.Thread(target=self._play_loop, name="replay", daemon=True)
        self._thread.start()

    # -- layout ------------------------------------------------------------------------------
    def _build(self) -> None:
        gui = self.server.gui
        meta = self.metadata
        gui.add_markdown(
            f"**Replay** of `{self.folder.name}`  \n{meta.get('env')} \u00b7 {meta.get('method')} \u00b7 "
            f"participant {meta.get('participant') or '-'} \u00b7 {effective_status(meta)} \u00b7 "
            f"{self.count} steps, {len(self.corrected)} corrected"
        )
        self.status = gui.add_markdown("")
        self.input_image = gui.add_image(_frame(self.steps["obs"][0]), label="the network's input", format="png")
        self.predicted_image = gui.add_image(_frame(self.steps["predicted"][0]), label="the world model's prediction", format="png")
        self.slider = gui.add_slider("step", min=1, max=max(self.count, 2), step=1, initial_value=1)
        self.slider.on_update(lambda _: self.show(int(self.slider.value) - 1))
        self.play_button = gui.add_button("Play", hint="Play from this step at the recorded rate")
        self.play_button.on_click(lambda _: self.toggle())
        back = gui.add_button("\u25c0 previous correction")
        forward = gui.add_button("next correction \u25b6")
        back.on_click(lambda _: self.jump(-1))
        forward.on_click(lambda _: self.jump(+1))
        steps = self.steps["step"].astype(np.float64)
        dims = self.steps["h"].shape[1]
        series = [{"label": "step"}]
        data = [steps]
        for d in range(dims):
            series.append({"label": f"h[{d}]", "stroke": PALETTE[d % 3], "width": 0, "points": {"show": True, "size": 4}})
            data.append(np.where(self.steps["h"][:, d] != 0, self.steps["h"][:, d], np.nan).astype(np.float64))
        for d in range(dims):
            series.append({"label": f"action[{d}]", "stroke": PALETTE[d % 3], "width": 1})
            data.append(self.steps["executed_action"][:, d].astype(np.float64))
        series.append({"label": "undone", "stroke": "#868e96", "width": 0, "points": {"show": True, "size": 7}})
        corrected = np.any(self.steps["h"] != 0, axis=1) | np.any(np.isfinite(self.steps["teacher_action"]), axis=1)
        data.append(np.where(self.withdrawn & corrected, 0.0, np.nan).astype(np.float64))
        series.append({"label": "now", "stroke": "#c92a2a", "width": 0, "points": {"show": True, "size": 10}})
        self._now = np.full(self.count, np.nan)
        data.append(self._now)
        self._timeline_data = data
        self.timeline = gui.add_uplot(
            data=tuple(data),
            series=tuple(series),
            title="Feedback timeline",
            aspect=2.0,
            scales={**uplot_scales(steps, np.array([-1.2, 1.2])), **NOT_TIME},
        )
        rows = read_episode_rows(self.folder)
        x = np.array([r["episode"] for r in rows], np.float64)
        train = np.array([r["return"] if not r["eval"] else np.nan for r in rows], np.float64)
        evaluation = np.array([r["return"] if r["eval"] else np.nan for r in rows], np.float64)
        gui.add_uplot(
            data=(x, train, evaluation),
            series=(
                {"label": "episode"},
                {"label": "training", "stroke": "#1c7ed6", "width": 2},
                {"label": "evaluation", "stroke": "#e8590c", "width": 0, "points": {"show": True, "size": 8}},
            ),
            title="Return per episode",
            aspect=1.6,
            scales=uplot_scales(x, train, evaluation),
        )

    # -- what the page shows ------------------------------------------------------------------
    def show(self, index: int) -> None:
        index = int(np.clip(index, 0, self.count - 1))
        self.index = index
        s = self.steps
        with self.server.atomic():
            self.input_image.image = _frame(s["obs"][index])
            self.predicted_image.image = _frame(s["predicted"][index])
            h = s["h"][index]
            teacher = s["teacher_action"][index]
            if np.any(np.isfinite(teacher)):
                feedback = f"teacher's action {np.round(teacher, 2).tolist()}"
            elif np.any(h != 0):
                feedback = f"h = {h.astype(int).tolist()}"
            else:
                feedback = "none"
            source = f" ({s['source'][index]}, {s['client'][index]})" if s["source"][index] else ""
            evaluation = " \u00b7 evaluation" if bool(s["eval"][index]) else ""
            if self.withdrawn[index] and feedback != "none":
                feedback += " \u00b7 withdrawn by an undo"
            self.status.content = (
                f"step **{int(s['step'][index])}** of {int(s['step'][-1])} \u00b7 episode {int(s['episode'][index])}, "
                f"t {int(s['t'][index])}{evaluation}  \n"
                f"agent {np.round(s['agent_action'][index], 2).tolist()} \u2192 executed "
                f"{np.round(s['executed_action'][index], 2).tolist()} \u00b7 reward {float(s['reward'][index]):.2f}  \n"
                f"feedback: {feedback}{source}"
            )
            self._now[:] = np.nan
            self._now[index] = 0.0
            self.timeline.data = tuple(self._timeline_data[:-1]) + (self._now.copy(),)
            if int(self.slider.value) != index + 1:
                self.slider.value = index + 1

    def jump(self, direction: int) -> None:
        """To the next (+1) or previous (-1) corrected step."""
        if not len(self.corrected):
            return
        if direction > 0:
            later = self.corrected[self.corrected > self.index]
            target = later[0] if len(later) else self.corrected[-1]
        else:
            earlier = self.corrected[self.corrected < self.index]
            target = earlier[-1] if len(earlier) else self.corrected[0]
        self.show(int(target))

    def toggle(self) -> None:
        if self._playing.is_set():
            self._playing.clear()
            self.play_button.label = "Play"
        else:
            self._playing.set()
            self.play_button.label = "Pause"

    def _play_loop(self) -> None:
        while not self._stop.is_set():
            if not self._playing.wait(0.1):
                continue
            started = time.monotonic()
            if self.index >= self.count - 1:
                self.toggle()
                continue
            self.show(self.index + 1)
            time.sleep(max(0.0, 1.0 / self.hz - (time.monotonic() - started)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        with contextlib.redirect_stdout(io.StringIO()):  # viser says goodbye on stdout
            self.server.stop()
