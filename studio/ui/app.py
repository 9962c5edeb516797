"""The browser studio: a viser page over the current session (a ``studio.runtime.protocol.Session``).
No learning code here.

    left   three large frames side by side: the scene as the teacher sees it, the network's 64x64
           input, the world model's predicted next frame (web_assets/studio.js lays them out)
           and under them the counters line (steps, time taught, the learner's iterations and updates)
    right  status (env, method, mode, the world model's verdict), help for the chosen method,
           correction buttons (held = corrects every step), run controls, env/method for a new
           session, live curves

Keys and button holds travel from the page's script (web_assets/studio.js) over the API
server's /ws/browser websocket into the FeedbackChannel, with press *and* release, so a held key
corrects every step until it is released; the script also stops the arrow keys from moving
viser's camera. UI callbacks only flip flags or write to the channel (O(1)). What the keys and
buttons are, and what they mean, is the session's (``session.controls``); the page script gets
them from the API, which asks the session too.

In the env step -> browser frame flow this is the last hop before the page: the UI publisher thread
waits for the session's ``view_changed``, encodes the View's three frames into one packet for the
API's ``WS /ws/frames`` (``studio.ui.frames``: the page draws them into canvases, far cheaper for the
browser than viser images) with the counters line in the same packet, and sends the status and the
curves through viser.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from importlib import resources

import cv2
import numpy as np

from studio.api.access import Doors
from studio.core.config import SERVE_METHODS, ServeConfig, task_of
from studio.core.methods import REGISTRY as METHOD_REGISTRY
from studio.core.methods import method as method_of
from studio.envs import TASKS
from studio.envs.stages import all_stages
from studio.runtime.evaluation import STOPPED, references_in_a_child
from studio.runtime.milestones import describe
from studio.runtime.protocol import Session
from studio.ui.frames import FrameHub, encode_frames
from studio.ui.gate import run_script_in_every_page, viser_server
from studio.ui.plots import NOT_TIME, uplot_scales

SCENE_LABEL = "Scene (what you see)"
INPUT_LABEL = "Agent's input (64x64)"
PREDICTED_LABEL = "Predicted next frame"
RETURN_TITLE = "Return per episode"
RETURN_LEGEND = "line: training episodes \u00b7 dots: evaluation episodes \u00b7 dashed: the expert \u00b7 dotted: random actions"
FEEDBACK_TITLE = "Feedback rate (% of steps corrected)"
LOSS_TITLE = "World-model loss (next-frame MSE)"
LOSS_LEGEND = "dashed: copying the frame, on the last episode; below it, the model knows how things move"
IMAGE_SIDE = 256  # the scene's longer side in pixels; the page scales every frame to its slot
STATUS_SECONDS = 0.25
# uPlot's y axis is 50 px wide by default, and "-3,400" is wider: the minus sign was cut off
_AXES = ({}, {"size": 72})
LOSS_SECONDS = 1.0


def web_asset(name: str) -> str:
    """A file of the package's web_assets (installed with the wheel, or the checkout's)."""
    return resources.files("studio").joinpath("web_assets", name).read_text(encoding="utf-8")


def _fit(frame: np.ndarray, side: int = IMAGE_SIDE) -> np.ndarray:
    h, w = frame.shape[:2]
    scale = side / max(h, w)
    interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_NEAREST
    return cv2.resize(np.ascontiguousarray(frame), (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=interpolation)


class StudioApp:
    """The viser server, its panels, and the thread that publishes the session's View.

    Args:
        session_factory: builds a session for a ServeConfig (a new session on env/method change).
        config: the first session's config.
        host, port: where viser listens.
        api_port: the API server's port, for the page's key script.
        doors: who may use the page port (``studio.api.access.Doors``: its names, its page's origins,
            the page secret that the page's URL carries and the page script presents to the API).
        study: a study to lead a participant through (``{"study", "participant", "studies"}``, and
            ``"pilot": True`` for a dry run kept apart from the participants): a
            StudyRunner makes the sessions, one per teaching phase, and the page shows the protocol's
            steps (consent, form, instructions, NASA-TLX, preference) over the studio between them.
    """

    def __init__(
        self,
        *,
        session_factory: Callable[..., Session],
        config: ServeConfig,
        host: str = "127.0.0.1",
        port: int = 8080,
        api_port: int = 8081,
        doors: Doors | None = None,
        study: dict | None = None,
    ) -> None:
        self._factory = session_factory
        self.api_port = api_port
        self.doors = doors if doors is not None else Doors.for_server(host=host, page_port=port)
        self.config, self.sessions_dir, self.study_runner = config, config.sessions_dir, None
        self.server = viser_server(host=host, port=port, doors=self.doors)
        self.server.gui.configure_theme(control_width="large", show_share_button=False, show_logo=False, titlebar_content=None)
        self.frames = FrameHub()  # the live frames, read by the API's WS /ws/frames
        self.session: Session | None = None if study is not None else session_factory(config)
        self._switching = threading.Lock()
        self._stop = threading.Event()
        self._study = study
        # (env, episode steps) -> the expert's and a random policy's returns on simulate's evaluation
        # seeds, the return curve's reference lines; worked out once per task in a child process
        self._references: dict = {}
        self._references_pending: set = set()
        self._reference_threads: list[threading.Thread] = []
        self._build()
        self._inject_script()
        if study is not None:
            from studio.study.runner import StudyRunner

            self.study_runner = StudyRunner(
                study["study"],
                study["participant"],
                studies=study["studies"],
                base=config,
                make_session=session_factory,
                on_session=self._use_session,
                pilot=bool(study.get("pilot")),
            )
        self._thread = threading.Thread(target=self._publish_loop, name="ui-publisher", daemon=True)
        self._thread.start()

    # -- layout --------------------------------------------------------------------------
    def _build(self) -> None:
        gui = self.server.gui
        self.banner = gui.add_markdown("", visible=False)
        self.learned = gui.add_markdown("", visible=False)  # "it has learned" (studio.runtime.milestones)
        self.status = gui.add_markdown("starting ...")  # env, method, mode, the world model's verdict
        self._counters = ""  # steps, time taught, iterations, updates: shown by the page script (_publish_status)
        with gui.add_folder("Teach"):
            self.help = gui.add_markdown("")
            # stages (studio.envs.stages): shown only for a session that has them
            self.stage_text = gui.add_markdown("", visible=False)
            self.next_stage_button = gui.add_button(
                "Next stage", visible=False, hint="End this episode; the next one teaches the next stage"
            )
            self.next_stage_button.on_click(lambda _: self.session and self.session.next_stage())
            self._buttons_folder = gui.add_folder("Corrections (hold)")
            self._correction_buttons: list = []
        with gui.add_folder("Run"):
            self.run_button = gui.add_button("Pause", hint="Stop or resume the control loop (in a study: the countdown too)")
            self.run_button.on_click(lambda _: self._toggle_run())
            if self._study is None:  # a study's sessions follow its protocol: no resets or evaluations in between
                self.reset_button = gui.add_button("Reset episode", hint="End this episode and start a new one")
                self.eval_button = gui.add_button("Evaluate", hint="Next episode: the policy acts alone, nothing learns")
                self.reset_button.on_click(lambda _: self.session and self.session.reset_episode())
                self.undo_button = gui.add_button(
                    "Undo last 3 s (Backspace)", hint="Take back the corrections of the last 3 seconds: the agent forgets them"
                )
                self.undo_button.on_click(lambda _: self.session and self.session.undo(client="page-button"))
                self.eval_button.on_click(lambda _: self.session and self.session.evaluate())
        if self._study is None:  # in a study the protocol decides the sessions
            with gui.add_folder("New session"):
                self.env_dropdown = gui.add_dropdown(
                    "Env", list(TASKS), initial_value=self.config.env if self.config.env in TASKS else TASKS[0]
                )
                self.method_dropdown = gui.add_dropdown(
                    "Method",
                    list(SERVE_METHODS),
                    initial_value=self.config.method if self.config.method in SERVE_METHODS else SERVE_METHODS[0],
                )
                self.new_button = gui.add_button("Start new session", hint="Close this session (it stays recorded) and start another")
                self.new_button.on_click(lambda _: threading.Thread(target=self._new_session, daemon=True).start())
        with gui.add_folder("Curves"):
            self.return_plot = gui.add_uplot(
                data=(np.zeros(0),) * 5,
                series=(
                    {"label": "episode"},
                    {"label": "training", "stroke": "#1c7ed6", "width": 2},
                    {"label": "evaluation", "stroke": "#e8590c", "width": 0, "points": {"show": True, "size": 8}},
                    {"label": "expert", "stroke": "#2b8a3e", "width": 1.5, "dash": (8, 5), "points": {"show": False}},
                    {"label": "random", "stroke": "#868e96", "width": 1.5, "dash": (2, 4), "points": {"show": False}},
                ),
                title=RETURN_TITLE,
                aspect=1.6,
                scales=NOT_TIME,
                axes=_AXES,
            )
            self.feedback_plot = gui.add_uplot(
                data=(np.zeros(0), np.zeros(0), np.zeros(0)),
                series=(
                    {"label": "episode"},
                    {"label": "feedback %", "stroke": "#2f9e44", "width": 2},
                    {"label": "undone", "stroke": "#e03131", "width": 0, "points": {"show": True, "size": 9}},
                ),
                title=FEEDBACK_TITLE,
                aspect=1.6,
                scales=NOT_TIME,
                axes=_AXES,
            )
            self.loss_plot = gui.add_uplot(
                data=(np.zeros(0),) * 3,
                series=(
                    {"label": "iteration"},
                    {"label": "loss", "stroke": "#862e9c", "width": 2},
                    {"label": "copying the frame", "stroke": "#868e96", "width": 1.5, "dash": (8, 5), "points": {"show": False}},
                ),
                title=LOSS_TITLE,
                aspect=1.6,
                scales=NOT_TIME,
                axes=_AXES,
            )
        self._rebuild_controls()

    def _rebuild_controls(self) -> None:
        for button in self._correction_buttons:
            button.remove()
        self._correction_buttons = []
        session = self.session
        self._button_controls = session.controls.all if session is not None else ()  # what the buttons were made for
        if session is None:
            self.help.content = ""
            return
        with self._buttons_folder:
            self._correction_buttons = [self.server.gui.add_button(c.label) for c in self._button_controls]
        self.help.content = session.controls.help
        self._publish_stage(session)

    def _inject_script(self) -> None:
        """Send the page script (keys, button holds, layout) to every client, current and future."""
        config = {
            "study": self._study is not None,
            "methods": {name: rule.label for name, rule in METHOD_REGISTRY.items()},
            "apiPort": self.api_port,
            "images": {SCENE_LABEL: "scene", INPUT_LABEL: "input", PREDICTED_LABEL: "predicted"},
            "curves": {RETURN_TITLE: RETURN_LEGEND, FEEDBACK_TITLE: "red points: episodes with an undo", LOSS_TITLE: LOSS_LEGEND},
            "guide": None if self._study is not None else first_time_guide(self.config.env, self.config.method),
        }
        source = web_asset("studio.js").replace("__STUDIO_CONFIG__", json.dumps(config))
        source = source.replace("__STUDIO_CSS__", json.dumps(web_asset("studio.css")))
        run_script_in_every_page(self.server, source)

    def _use_session(self, session: Session | None) -> None:
        """A study's next session (from the StudyRunner's thread)."""
        with self._switching:
            self.session = session
            self._rebuild_controls()
            self._last_episodes = -1

    # -- callbacks -------------------------------------------------------------------------
    def _toggle_run(self) -> None:
        if self.session is not None:
            self.session.set_running(not self.session.running)

    def _new_session(self) -> None:
        if not self._switching.acquire(blocking=False):
            return
        try:
            old = self.session
            config = _replace_task(old.config, self.env_dropdown.value, self.method_dropdown.value)
            self.status.content = f"starting a new session: {config.env}, {method_of(config.method).title} ..."
            old.channel.release_all()
            old.close()
            self.session = self._factory(config)
            self._rebuild_controls()
            self._last_episodes = -1
        finally:
            self._switching.release()

    # -- publishing ------------------------------------------------------------------------
    def _publish_loop(self) -> None:
        last_step, last_status, last_loss = -1, 0.0, 0.0
        self._last_episodes = -1
        while not self._stop.is_set():
            started = time.monotonic()
            session = self.session
            if session is None:  # a study before its first teaching phase
                time.sleep(0.1)
                continue
            view = session.view
            self._want_references(session.config)
            try:
                counters = self._counters
                if started - last_status >= STATUS_SECONDS:
                    last_status = started
                    self._publish_status(session, view)
                if view.step != last_step or self._counters != counters:  # paused, the learner still counts up
                    last_step = view.step
                    self.frames.publish(encode_frames(view.step, _fit(view.scene), view.obs, view.predicted, status=self._counters))
                if len(session.episodes) != self._last_episodes:
                    self._last_episodes = len(session.episodes)
                    self._publish_episodes(session)
                if started - last_loss >= LOSS_SECONDS:
                    last_loss = started
                    curve = list(session.learner.loss_curve)
                    if curve:
                        x, y = zip(*curve[-2000:])
                        x, y = np.array(x, np.float64), np.array(y, np.float64)
                        quality = session.prediction_quality or {}
                        copy = np.full(x.shape, quality.get("copy_eval_loss") or math.nan, np.float64)
                        self.loss_plot.data = (x, y, copy)
                        _set(self.loss_plot, "scales", uplot_scales(x, y, copy))
            except Exception as exc:  # a UI glitch must never stop the session
                self.banner.content = f"**UI error:** {type(exc).__name__}: {exc}"
                self.banner.visible = True
            # wait for the next step's View (polling at the loop's own rate skipped a frame whenever
            # the two clocks drifted past each other)
            session.view_changed.wait(timeout=STATUS_SECONDS)
            session.view_changed.clear()

    def _want_references(self, config: ServeConfig) -> None:
        key = _reference_key(config)
        if key in self._references or key in self._references_pending:
            return
        self._references_pending.add(key)

        def work() -> None:
            references = references_in_a_child(config.env, config.episode_steps, self._stop)
            if references is STOPPED:
                return
            self._references[key] = references
            self._last_episodes = -1  # the return curve is drawn again, with its lines

        thread = threading.Thread(target=work, name="ui-references", daemon=True)
        self._reference_threads.append(thread)
        thread.start()

    def _publish_status(self, session: Session, view) -> None:
        config = session.config
        taught = int(view.taught_seconds)
        mode = "evaluating (the policy alone)" if view.evaluating else ("teaching" if session.running else "paused")
        learner = session.learner
        if session.running and not view.evaluating and learner.learner.resting:
            quiet = learner.learner.rest_after / config.hz
            mode += f" · learning rests (no correction for {quiet:g} s): what it was taught stays; correct it to go on"
        loss = f", loss {learner.loss_curve[-1][1]:.4f}" if learner.loss_curve else ""
        # The counters change with every step: they travel in the frames' packets and the page script
        # writes them as plain text under the frames. Sent through viser's markdown 4 times a second,
        # they cost the page's main thread 6-25 ms each, and a key press that came meanwhile waited
        # (docs/history/real-time.md). The panel's line changes only with the mode and each episode.
        self._counters = (
            f"episode {view.episode}, step {view.episode_step} \u00b7 total steps {view.step} \u00b7 "
            f"time taught {taught // 60}:{taught % 60:02d} \u00b7 world model: {learner.wm_iterations} "
            f"iterations{loss} \u00b7 policy updates {learner.policy_updates}"
        )
        _set(
            self.status,
            "content",
            f"**{config.env}** \u00b7 **{method_of(config.method).title}** \u00b7 {mode}" + prediction_line(session.prediction_quality),
        )
        _set(self.run_button, "label", "Start" if not session.running else "Pause")  # only changes reach the page
        self._publish_stage(session)
        learned = describe(session.milestones.best)
        _set(self.learned, "content", learned)
        _set(self.learned, "visible", bool(learned))
        error = session.error
        checkpoint_error = learner.checkpoint_error
        _set(self.banner, "visible", error is not None or checkpoint_error is not None)
        if error is not None:
            _set(self.banner, "content", f"<span style='color:#c92a2a'>**Learning stopped:** {error}</span>")
        elif checkpoint_error is not None:
            _set(
                self.banner,
                "content",
                f"<span style='color:#e8590c'>**The learner's state is not being saved** (the steps still are): {checkpoint_error}</span>",
            )

    def _publish_stage(self, session: Session) -> None:
        """The stage line, the Next stage button, and which correction buttons count in this stage."""
        stage = session.stage_info
        _set(self.stage_text, "visible", stage is not None)
        _set(self.next_stage_button, "visible", stage is not None and session.config.clock == "realtime")
        if stage is None:
            return
        taught = stage["taught"]
        keys = ", ".join(c.key_label for c in self._button_controls if np.any(c.h[taught] != 0))
        then = f" Next: **{stage['next']}**." if stage["next"] else " This is the last stage."
        _set(
            self.stage_text,
            "content",
            f"**Stage {stage['index'] + 1} of {stage['count']}: {stage['name']}** \u00b7 "
            f"{stage['description'] or 'teaches action ' + str(taught)}  \nactive keys: {keys}.{then}",
        )
        _set(self.next_stage_button, "disabled", stage["next"] is None)
        for control, button in zip(self._button_controls, self._correction_buttons):
            _set(button, "disabled", not bool(np.any(control.h[taught] != 0)))

    def _publish_episodes(self, session: Session) -> None:
        episodes = list(session.episodes)
        references = self._references.get(_reference_key(session.config))
        # episode 0 carries only the reference lines, so that they are lines from the first episode on
        x = np.array([0] + [e.episode for e in episodes], np.float64)
        train = np.array([math.nan] + [e.ret if not e.evaluation else math.nan for e in episodes], np.float64)
        evaluation = np.array([math.nan] + [e.ret if e.evaluation else math.nan for e in episodes], np.float64)
        expert, random = (
            np.full(x.shape, value, np.float64)
            for value in ((references["oracle_return"], references["random_return"]) if references else (math.nan, math.nan))
        )
        self.return_plot.data = (x, train, evaluation, expert, random)
        _set(self.return_plot, "scales", uplot_scales(x, train, evaluation, expert, random))
        trained = [e for e in episodes if not e.evaluation]
        feedback_x = np.array([e.episode for e in trained], np.float64)
        feedback_y = np.array([100.0 * e.feedback_steps / max(1, e.length) for e in trained], np.float64)
        undone_in = {u["episode"] for u in getattr(session, "undos", ())}  # a red point: an undo in that episode
        undone = np.where([e.episode in undone_in for e in trained], feedback_y, math.nan).astype(np.float64)
        self.feedback_plot.data = (feedback_x, feedback_y, undone)
        _set(self.feedback_plot, "scales", uplot_scales(feedback_x, feedback_y))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for thread in self._reference_threads:  # each ends its child process soon after _stop
            thread.join(timeout=5)
        if self.study_runner is not None:
            self.study_runner.close()
        elif self.session is not None:
            self.session.close()
        self.server.stop()


# what a newcomer should see once the agent has learned, per task
GOOD = {
    "pendulum": (
        "The rod swings up and stays upright. The swing-up needs pumping: push along the swing, back and "
        "forth, until the rod goes over the top; then small taps keep it up."
    ),
    "mountaincar": (
        "The car reaches the flag on the right. It is too weak to drive straight up: push it back and forth to rock it higher each time."
    ),
    "lunarlander": "The lander comes down slowly between the flags and settles on both legs.",
    "pusht": "The round navy agent pushes the gray T onto the light green T and leaves it there, turned to match.",
    "carracing": "The car follows the road at speed. The bottom half of the agent's view is hidden: it must remember.",
    "conveyor": (
        "The blue end effector meets each orange on the dashed working line (a green ring; red is a miss) and, "
        "in the pear stage, lifts over each pear. The agent never sees that line, only the camera window above "
        "the white line: it must remember where each object was."
    ),
}


def first_time_guide(env: str, method: str) -> dict:
    """The page's first-time guide: what to press, what to watch, what good looks like."""
    press = method_of(method).guide
    return {
        "title": "How to teach the agent",
        "steps": [
            press,
            "Left to right: the scene, the small gray picture the agent sees, and the world model's guess of the "
            "next picture. The guess starts as noise and sharpens as the agent learns how things move.",
            "The return curve below: higher is better. The dashed line is the expert, the dotted one random actions.",
            GOOD.get(task_of(env), "Good looks like the task done without your help."),
        ],
        "good": "When the agent does the task on its own, the panel on the right says so.",
    }


def prediction_line(quality: dict | None) -> str:
    """The status line's verdict on the world model: its next-frame error on the last episode beside
    the error of copying the frame ("nothing moves"), which a model that knows the dynamics beats."""
    if not quality or quality.get("wm_eval_loss") is None:
        return ""
    wm, copy = quality["wm_eval_loss"], quality["copy_eval_loss"]
    verdict = "beats" if wm < copy else "not yet better than"
    return f"  \nprediction error {wm:.5f} {verdict} copying the frame ({copy:.5f}), episode {quality.get('episode', '?')}"


def _reference_key(config: ServeConfig) -> tuple:
    return config.env, config.episode_steps


def _set(handle, attribute: str, value) -> None:
    if getattr(handle, attribute) != value:
        setattr(handle, attribute, value)


def _replace_task(config: ServeConfig, env: str, method: str) -> ServeConfig:
    from studio.core.config import serve_config

    keep = {k: getattr(config, k) for k in ("seed", "hz", "sessions_dir", "participant", "record_predictions")}
    return serve_config(
        env=env, method=method, model=config.model, world_model=config.world_model, curriculum=all_stages(env, config.curriculum), **keep
    )
