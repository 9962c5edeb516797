"""`studio teach`: the scripted teacher client of a running `studio serve`.

It connects to ``/ws/teacher``, and for every step the server announces it asks the very
``SimulatedTeacher`` that `studio simulate` asks, on a ``MirrorEnv`` holding the true state the
server sent (the server must run with ``--allow-scripted-teacher``), and sends the answer back.
The teacher's random draws come from the same seeded stream as simulate's (``[seed, 3]``), so
`studio serve --clock lockstep` + `studio teach` reproduce a `studio simulate` run, mistakes
(--error-prob, --error-model, --demo-noise) included; an answer that is a mistake carries
``"erred": true``, so the session records which steps the teacher got wrong.

If the server goes away, the client waits for it and reconnects; within one session it resends
the answer to a step it already answered (a step announced again after a reconnect), so its
random stream stays in step with the session. It ends when the server says the session ended.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
import urllib.parse

import numpy as np

from studio.core.config import override, task_defaults
from studio.core.errors import StudioError
from studio.teachers import SimulatedTeacher, check_oracle, load_oracle
from studio.teachers.mirror import MirrorEnv

RECONNECT_SECONDS = 0.5


@dataclasses.dataclass
class TeachOptions:
    url: str = "http://127.0.0.1:8081"
    oracle: str | None = None
    teacher: dict = dataclasses.field(default_factory=dict)  # TeacherConfig fields to override
    seed: int | None = None  # default: the session's seed
    token: str | None = None
    wait_seconds: float = 60.0  # give up after this long without a server
    quiet: bool = False
    client: str = "teach"
    follow: bool = False  # after a session ends, wait for the server's next one (a study's phases)


def teacher_url(url: str, *, client: str, token: str | None) -> str:
    """``http://host:port`` (or ``ws://``) -> the teacher websocket's address."""
    parsed = urllib.parse.urlparse(url if "://" in url else f"http://{url}")
    if parsed.scheme not in ("http", "https", "ws", "wss") or not parsed.hostname:
        raise StudioError(f"--url {url!r}: give the API's address, e.g. http://127.0.0.1:8081")
    scheme = "wss" if parsed.scheme in ("https", "wss") else "ws"
    query = {"client": client}
    if token:
        query["token"] = token
    return f"{scheme}://{parsed.netloc}/ws/teacher?{urllib.parse.urlencode(query)}"


class ScriptedTeacher:
    """One session's teacher: the mirror env, the SimulatedTeacher and the answers given."""

    def __init__(self, hello: dict, options: TeachOptions) -> None:
        if not hello.get("state"):
            raise StudioError(
                "the server does not send the true state: start it with `studio serve --allow-scripted-teacher` (an oracle needs the state)"
            )
        self.session, self.method = hello["session"], hello["method"]
        self.mirror = MirrorEnv(hello["env"], hello.get("episode_steps"))
        if self.mirror.action_dim != hello["action_dim"]:
            raise StudioError(
                f"the server's env has {hello['action_dim']} action dimension(s), the local {hello['env']!r} "
                f"{self.mirror.action_dim}: run studio teach from the same studio version"
            )
        name = options.oracle or hello["env"]
        oracle = load_oracle(options.oracle, hello["env"])
        check_oracle(oracle, self.mirror.local, name)
        config = override(task_defaults(hello["env"]).teacher, **options.teacher)
        seed = options.seed if options.seed is not None else hello["seed"]
        self.teacher = SimulatedTeacher(oracle=oracle, config=config, rng=np.random.default_rng([seed, 3]), method=self.method)
        self.episode = None
        self.answers: dict[int, dict] = {}  # the last few answers, by step, to resend after a reconnect
        self.corrections = 0
        self.mistakes = 0

    def on_episode(self, message: dict) -> None:
        if message["episode"] != self.episode:
            self.episode = message["episode"]
            self.teacher.reset()
        self.mirror.set_context(message.get("context"))

    def on_step(self, message: dict) -> dict | None:
        step = message["step"]
        if message.get("evaluating"):
            return None  # the policy acts alone
        if step in self.answers:
            return self.answers[step]
        if message.get("episode") != self.episode:  # joined mid-episode (a real-time session)
            self.episode = message.get("episode")
            self.teacher.reset()
        self.mirror.set_state(message["state"])
        taught = np.asarray(message["taught"], bool) if "taught" in message else None  # a stage's dims (stages)
        correction = self.teacher.correct(
            self.mirror, np.asarray(message["agent_action"], np.float32), step - 1, taught, int(message.get("stage_start", 0))
        )
        if correction.action is not None:
            answer = {"type": "action", "step": step, "action": [float(a) for a in correction.action]}
        elif np.any(correction.h != 0):
            answer = {"type": "feedback", "step": step, "h": [int(h) for h in correction.h]}
        else:
            answer = {"type": "none", "step": step}
        if correction.erred and answer["type"] != "none":
            answer["erred"] = True  # the session records which answers were the simulated mistakes
        self.corrections += answer["type"] != "none"
        self.mistakes += bool(answer.get("erred"))
        self.answers[step] = answer
        for old in [s for s in self.answers if s < step - 10]:
            del self.answers[old]
        return answer


def teach(options: TeachOptions) -> int:
    """Teach until the server ends the session; returns the exit code."""
    from tqdm import tqdm
    from websockets.exceptions import ConnectionClosed, InvalidStatus
    from websockets.sync.client import connect

    address = teacher_url(options.url, client=options.client, token=options.token)
    shown = teacher_url(options.url, client=options.client, token="***" if options.token else None)
    teacher: ScriptedTeacher | None = None
    bar = None
    last_seen = time.monotonic()
    errors = 0
    ended: list[str] = []  # sessions taught to their end
    while True:
        try:
            with connect(address, open_timeout=5, max_size=8 << 20) as ws:
                hello = json.loads(ws.recv(timeout=10))
                if hello.get("type") == "error":  # e.g. a study between its teaching phases
                    raise ConnectionError(hello.get("message"))
                if hello.get("type") != "hello":
                    raise StudioError(f"{shown}: expected a hello message, got {hello!r:.200}")
                last_seen = time.monotonic()
                if hello["session"] in ended:  # still the session we finished: wait for the next one
                    for _ in ws:
                        last_seen = time.monotonic()
                    continue
                if teacher is None or teacher.session != hello["session"]:
                    teacher = ScriptedTeacher(hello, options)
                    if bar is not None:
                        bar.close()
                    bar = tqdm(
                        total=hello.get("steps"),
                        unit="step",
                        desc=f"teach {hello['env']} {hello['method']}",
                        disable=options.quiet,
                        file=sys.stderr,
                        initial=hello.get("step", 0),
                    )
                for text in ws:
                    last_seen = time.monotonic()
                    message = json.loads(text)
                    kind = message.get("type")
                    if kind == "episode":
                        teacher.on_episode(message)
                    elif kind == "step":
                        answer = teacher.on_step(message)
                        if answer is not None:
                            ws.send(json.dumps(answer))
                        bar.n = message["step"]
                        bar.set_postfix(episode=message["episode"], corrections=teacher.corrections, refresh=False)
                        bar.update(0)
                    elif kind == "evaluation":
                        bar.write(
                            f"step {message['step']}: evaluation return {message['return_mean']:.1f} "
                            f"(normalised {message['normalized']:.2f})"
                        )
                    elif kind == "error":
                        errors += 1
                        bar.write(f"server: {message['message']}")
                    elif kind == "end":
                        bar.close()
                        print(
                            f"studio teach: the session ended at step {message['step']} ({message['status']}); "
                            f"{teacher.corrections} corrections sent"
                            + (f", {teacher.mistakes} of them mistakes" if teacher.mistakes else ""),
                            flush=True,
                        )
                        ended.append(teacher.session)
                        if not options.follow:
                            return 0
                        break
        except InvalidStatus as exc:
            code = exc.response.status_code
            raise StudioError(
                f"{shown}: the server refused the connection (HTTP {code})" + ("; pass its --token" if code in (401, 403) else "")
            ) from None
        except (OSError, ConnectionClosed, TimeoutError):
            pass
        if time.monotonic() - last_seen > options.wait_seconds:
            if options.follow and ended:
                print(f"studio teach: taught {len(ended)} session(s); the server is gone", flush=True)
                return 0
            raise StudioError(
                f"no studio server at {shown} for {options.wait_seconds:.0f} s (start one with `studio serve --allow-scripted-teacher`)"
            )
        time.sleep(RECONNECT_SECONDS)
