"""Shared test helpers: a filled raw history and the policy's action on it."""

import numpy as np
import torch

from studio.learners.buffers import History


def filled_history(length: int = 4, action_dim: int = 2, seed: int = 1) -> History:
    """A history of random frames and actions, every step inside the episode."""
    rng = np.random.default_rng(seed)
    history = History(length, action_dim)
    history.reset(rng.random((64, 64)).astype(np.float32))
    for _ in range(length):
        history.push(rng.uniform(-1, 1, action_dim).astype(np.float32), rng.random((64, 64)).astype(np.float32))
    return history


def policy_action(net, history: History) -> np.ndarray:
    """What the policy outputs for the history's current frame, s_t recomputed as in training."""
    frames, actions, valid = history.snapshot()
    with torch.no_grad():
        s = net.policy_state(torch.from_numpy(frames / 255.0).float()[None], torch.from_numpy(actions)[None], torch.from_numpy(valid)[None])
        return net.policy(s)[0].numpy()


# -- the browser tests' Chromium (Debian's, driven by Playwright; never a browser download) ----------
CHROMIUM = __import__("os").environ.get("STUDIO_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate, timeout: float = 10.0) -> bool:
    """Poll ``predicate`` every 50 ms until it holds (True) or ``timeout`` seconds pass (False)."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def served_page(log_path, timeout: float = 60.0) -> str | None:
    """The page address (with its key) that a `studio serve` child printed into ``log_path``, once it has."""
    import re
    import time
    from pathlib import Path

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = re.search(r"studio: serving (http://\S+\?token=\S+)", Path(log_path).read_text(errors="replace"))
        if found:
            return found.group(1)
        time.sleep(0.1)
    return None


def record_session(root, *, episode_steps: int, key: str, h: float, before: float, hold: float, after: float):
    """A short real-time mountain-car session in ``root`` with ``key`` held (D-COACH h) in the middle;
    returns its folder once closed."""
    import time

    from studio.core.config import serve_config
    from studio.runtime.session import TeachingSession

    session = TeachingSession(serve_config(env="mountaincar", sessions_dir=str(root), episode_steps=episode_steps))
    time.sleep(before)
    session.channel.press(client="tab-1", control=key, source="keyboard", h=np.array([h]))
    time.sleep(hold)
    session.channel.release(client="tab-1", control=key)
    time.sleep(after)
    session.close()
    return session.folder


def run_cli(*args):
    """`studio ARGS` inside this process, without an interpreter's start-up (2-4 s a call here): a
    CompletedProcess with the exit code and what was printed. argparse's errors exit through
    SystemExit; any other exception propagates and fails the test, as a traceback would. For the
    paths that end before anything starts (bad flags, bad files); a real process stays the test of
    the entry point itself."""
    import contextlib
    import io
    import subprocess

    from studio.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:
            code = 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 1
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())


def assert_the_mirror_gives_the_oracles_action(task: str, steps: int) -> None:
    """A remote teacher's mirror of ``task``, set from each step's state, gets the oracle's action
    exactly, over ``steps`` steps of the oracle driving."""
    from studio.envs import make_env
    from studio.teachers import ORACLES
    from studio.teachers.mirror import MirrorEnv

    env, mirror = make_env(task), MirrorEnv(task)
    oracle = ORACLES[task]
    _, info = env.reset(seed=4)
    for _ in range(steps):
        mirror.set_state(info["state"])
        action = oracle(env.env)
        np.testing.assert_array_equal(oracle(mirror.env), action)
        _, _, _, _, info = env.step(env.normalize_action(action))


def assert_the_checker_passes_and_the_spec_rebuilds(task: str) -> None:
    """gymnasium's env checker passes on ``task``, and ``gym.make(env.spec)`` resets to the same frame."""
    import warnings

    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    from studio.envs import make_env

    env = make_env(task)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env)
    again = gym.make(env.spec)
    first, _ = env.reset(seed=3)
    second, _ = again.reset(seed=3)
    np.testing.assert_array_equal(first, second)
