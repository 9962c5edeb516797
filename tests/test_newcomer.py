"""A newcomer's check: the README's commands run as written on a fresh clone.

The module clones the repository's committed HEAD (`git clone`, so only what is committed counts)
into a temporary folder and runs there, through `make`, what the README tells a newcomer to run:

- `make serve`: the printed address (with its `?token=`) serves the page, `--open` hands that
  same address to the browser, the API answers the page, and Ctrl-C (SIGINT to the whole process
  group, as a terminal sends it) ends the session cleanly, recorded under `sessions/`;
- `make simulate`, tiny (the same target with `SIMULATE_FLAGS`): it writes the curves where the
  README says;
- `make docs`: it writes `build/site/index.html`;
- `.venv/bin/studio COMMAND --help` for every command in the README's command list.

`make test` itself is not run here: it is what CI runs (the whole suite, this module included).

The commands are read from the README's text (its ``` blocks and its `make X`, `studio ...` and
`.venv/bin/studio ...` mentions); ``CHECKS`` says how each one is checked, and a command the README
names that ``CHECKS`` lacks fails the test, as does an entry of ``CHECKS`` the README no longer
names.

The clone reuses this checkout's .venv rather than installing one (minutes): a folder of links to
its parts with the clone's own `.installed` stamp, newer than the clone's pyproject.toml, so that
`make` does not reinstall (checked with `make -q`), and nothing of this checkout's .venv is touched.
Its editable install points at this checkout's `studio/`, so PYTHONPATH puts the clone's first (as
a newcomer's own `pip install -e .` would). BROWSER is a script that records the address `--open`
gives it and stays open a while, as a console browser would; no browser opens.
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import re
import shutil
import signal
import subprocess
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from helpers import free_port

ROOT = Path(__file__).resolve().parents[1]

# Every command the README names, and how this module checks it. A tiny form is what runs; the
# outputs are paths the README promises (each must be named in the README's text).
CHECKS = {
    "make serve": {"test": "test_make_serve", "outputs": ["sessions/"]},
    "make simulate": {
        "test": "test_make_simulate_tiny",
        "tiny": "SIMULATE_FLAGS=--steps 30 --seeds 1 --eval-every 30 --eval-episodes 1 --episode-steps 30",
        "outputs": ["runs/pendulum_dcoach/curves.png"],
    },
    "make docs": {"test": "test_make_docs", "outputs": ["build/site/index.html"]},
    "make test": {"test": None, "why": "not run: it is what CI runs, this module included"},
    ".venv/bin/studio COMMAND": {"test": "test_every_listed_command_has_help"},
    "studio COMMAND --help": {"test": "test_every_listed_command_has_help"},
}
# `studio NAME` in the text, NAME one of the command list's: checked by its --help.
LISTED = "studio NAME (a listed command)"

MAKE_VARIABLES = ("MAKEFLAGS", "MFLAGS", "MAKELEVEL", "MAKEOVERRIDES", "MAKE_TERMINATE")


# -- what the README says ------------------------------------------------------------------------


def readme_commands(text: str) -> list[str]:
    """The commands the README names, in order, each once: the lines of its shell ``` blocks
    (comments dropped) and its inline `make X`, `studio ...` and `.venv/bin/studio ...`."""
    found = []
    for language, block in re.findall(r"```([a-z]*)\n(.*?)```", text, re.S):
        if language in ("", "sh", "bash", "shell", "console"):
            for line in block.splitlines():
                line = line.split(" #")[0].strip().removeprefix("$ ")
                if line:
                    found.append(line)
    prose = re.sub(r"```.*?```", "", text, flags=re.S)
    for span in re.findall(r"`([^`\n]+)`", prose):
        if re.match(r"(make|studio|\.venv/bin/studio|\./\.venv/bin/studio) ", span):
            found.append(span.strip())
    return list(dict.fromkeys(found))


def listed_commands(text: str) -> list[str]:
    """The command names of the README's command list (`## The commands`: `- `NAME`, `NAME`: ...`)."""
    section = re.search(r"^## The commands\n(.*?)(?=^## )", text, re.S | re.M)
    assert section, "the README has no '## The commands' section"
    names = []
    for line in section.group(1).splitlines():
        if line.startswith("- "):
            names += re.findall(r"`([a-z][a-z-]*)`", line[2:].split(":")[0])
    return names


def check_of(command: str, listed: list[str]) -> str | None:
    """The CHECKS key for a README command (None: nothing checks it)."""
    if command in CHECKS:
        return command
    named = re.fullmatch(r"studio ([a-z][a-z-]*)", command)
    if named and named.group(1) in listed:
        return LISTED
    return None


# -- the fresh clone -----------------------------------------------------------------------------


def _git(*args, cwd=ROOT) -> str:
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True, timeout=60).stdout.strip()


@pytest.fixture(scope="module")
def clone(tmp_path_factory):
    """A fresh clone of HEAD, with this checkout's .venv lent to it: (folder, environment)."""
    for tool in ("git", "make"):
        if shutil.which(tool) is None:
            pytest.skip(f"a newcomer's check needs `{tool}`, which is not on PATH")
    try:
        top = _git("rev-parse", "--show-toplevel")
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"{ROOT} is not a git checkout, so there is nothing to clone ({exc.stderr.strip()})")
    if Path(top).resolve() != ROOT:
        pytest.skip(f"{ROOT} is not the top of a git checkout ({top} is)")
    venv = ROOT / ".venv"
    if not (venv / "bin" / "studio").exists():
        pytest.skip(f"no installed {venv}: run `make install` first (this check lends it to the clone)")
    folder = tmp_path_factory.mktemp("newcomer") / "studio"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(folder)], check=True, timeout=120)
    head = _git("rev-parse", "HEAD")
    assert _git("rev-parse", "HEAD", cwd=folder) == head
    # The clone's .venv: links to this checkout's, and a stamp of its own (make compares mtimes).
    (folder / ".venv").mkdir()
    for part in venv.iterdir():
        if part.name != ".installed":
            (folder / ".venv" / part.name).symlink_to(part)
    stamp = folder / ".venv" / ".installed"
    stamp.touch()
    newest = max((folder / "pyproject.toml").stat().st_mtime, (folder / ".venv/bin/python").stat().st_mtime)
    later = max(time.time(), newest + 1)
    os.utime(stamp, (later, later))
    env = {k: v for k, v in os.environ.items() if k not in MAKE_VARIABLES}
    env["PYTHONPATH"] = os.pathsep.join([str(folder), *filter(None, [os.environ.get("PYTHONPATH")])])
    browser = folder.parent / "browser"
    opened = folder.parent / "opened.txt"
    released = folder.parent / "released"
    # a browser that records the address and stays open until the test releases it (60 s at most)
    browser.write_text(
        f'#!/bin/sh\necho "$1" >> {opened}\ni=0; while [ ! -e {released} ] && [ $i -lt 600 ]; do sleep 0.1; i=$((i + 1)); done\n'
    )
    browser.chmod(0o755)
    env["BROWSER"] = str(browser)
    env["PYTHONUNBUFFERED"] = "1"
    up_to_date = subprocess.run(["make", "-q", ".venv/.installed"], cwd=folder, env=env, capture_output=True, timeout=30)
    assert up_to_date.returncode == 0, "make would reinstall the clone's .venv: its stamp is not newer than pyproject.toml"
    where = subprocess.run(
        [str(folder / ".venv/bin/python"), "-c", "import studio; print(studio.__file__)"],
        cwd=folder,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert Path(where.stdout.strip()).resolve().is_relative_to(folder.resolve()), where
    readme = (folder / "README.md").read_text()
    return {"folder": folder, "env": env, "head": head, "readme": readme, "opened": opened, "released": released}


def _make(clone, *args, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(["make", *args], cwd=clone["folder"], env=clone["env"], capture_output=True, text=True, timeout=timeout)


def _dry_run(clone, target: str, variable: str) -> str:
    """What `make -n target variable` would run; fails where the committed Makefile ignores the variable."""
    name, _, value = variable.partition("=")
    dry = _make(clone, "-n", target, variable, timeout=30).stdout
    assert value in dry, (
        f"the committed Makefile's `{target}` target ignores {name} (it would run: {dry.strip()}); "
        f"this check needs `$({name})` after the written flags (is the Makefile committed?)"
    )
    return dry


def _outputs_are_named(clone, command: str) -> None:
    for path in CHECKS[command].get("outputs", []):
        assert f"`{path}`" in clone["readme"], f"CHECKS says `{command}` writes {path}, which the README does not name"


# -- the checks ----------------------------------------------------------------------------------


def test_every_readme_command_has_a_check(clone):
    text = clone["readme"]
    commands = readme_commands(text)
    listed = listed_commands(text)
    assert len(listed) >= 5, listed
    unchecked = [c for c in commands if check_of(c, listed) is None]
    assert not unchecked, f"the README names commands that tests/test_newcomer.py does not check (add them to CHECKS): {unchecked}"
    stale = [key for key in CHECKS if key not in commands]
    assert not stale, f"CHECKS has commands the README no longer names: {stale}"
    defined = set(globals())
    assert all(entry["test"] in defined for entry in CHECKS.values() if entry["test"]), "a CHECKS entry names a missing test"


def test_the_readme_lists_every_command(clone):
    """The command list is the README's whole CLI: a command `studio --help` has and the list lacks fails."""
    code = (
        "import argparse; from studio.cli import build_parser; "
        "print(*[n for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction) for n in a.choices])"
    )
    result = subprocess.run(
        [".venv/bin/python", "-c", code], cwd=clone["folder"], env=clone["env"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    cli = result.stdout.split()
    assert len(cli) >= 5, cli
    listed = listed_commands(clone["readme"])
    assert not set(cli) - set(listed), f"the README's command list lacks {sorted(set(cli) - set(listed))}"
    assert not set(listed) - set(cli), f"the README lists commands the CLI lacks: {sorted(set(listed) - set(cli))}"


def test_every_listed_command_has_help(clone):
    """`.venv/bin/studio COMMAND --help`, for every command the README's list names: exit 0 and usage."""
    listed = listed_commands(clone["readme"])

    def help_of(name):
        return name, subprocess.run(
            [".venv/bin/studio", name, "--help"], cwd=clone["folder"], env=clone["env"], capture_output=True, text=True, timeout=120
        )

    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        results = dict(pool.map(help_of, listed))
    failed = {
        name: (r.returncode, (r.stderr or r.stdout)[-500:])
        for name, r in results.items()
        if r.returncode != 0 or not r.stdout.startswith(f"usage: studio {name}")
    }
    assert not failed, f"`.venv/bin/studio COMMAND --help` failed for: {failed}"


def test_make_serve(clone):
    """`make serve`: it prints the page's address (with its key) even while the browser that --open
    started is still running, the address serves the page and is what --open opened, the API answers
    the page; Ctrl-C ends the session cleanly, recorded under sessions/."""
    _outputs_are_named(clone, "make serve")
    readme = clone["readme"]
    address = re.search(r"`http://127\.0\.0\.1:(\d+)/\?token=\.\.\.`", readme)
    assert address, "the README no longer shows the page's address (http://127.0.0.1:PORT/?token=...)"
    serve_help = subprocess.run(
        [".venv/bin/studio", "serve", "--help"], cwd=clone["folder"], env=clone["env"], capture_output=True, text=True, timeout=60
    ).stdout
    assert re.search(rf"--port PORT\s+port of the browser UI \(default: {address.group(1)}\)", serve_help), (
        f"the README's address has port {address.group(1)}, which is not serve's default"
    )
    # Its own ports (the README's are 8080 and 8081), so that a studio already serving does not clash.
    port, api_port = free_port(), free_port()
    while api_port == port:
        api_port = free_port()
    flags = f"SERVE_FLAGS=--port {port} --api-port {api_port}"
    _dry_run(clone, "serve", flags)
    opened, released = clone["opened"], clone["released"]
    opened.unlink(missing_ok=True)
    released.unlink(missing_ok=True)
    problems = []  # what a newcomer would trip over, all reported together
    proc = subprocess.Popen(
        ["make", "serve", flags],
        cwd=clone["folder"],
        env=clone["env"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        start_new_session=True,  # a process group of its own, as a terminal's foreground job
    )
    lines: list[str] = []
    serving = threading.Event()

    def read():
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("studio: serving "):
                serving.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        deadline, browser_since = time.monotonic() + 120, None
        while not serving.wait(0.2):
            assert proc.poll() is None, f"`make serve` ended ({proc.returncode}) before serving:\n{''.join(lines)}"
            assert time.monotonic() < deadline, f"`make serve` printed no address within 120 s:\n{''.join(lines)}"
            if browser_since is None and opened.exists():
                browser_since = time.monotonic()
            if browser_since is not None and time.monotonic() - browser_since > 8 and not released.exists():
                problems.append(
                    "`make serve` prints the page's address only once the browser that --open started returns: "
                    "a console browser (www-browser, w3m, lynx: Python's webbrowser picks one on a headless "
                    "machine with TERM set) or a BROWSER command that stays open hides it"
                )
                released.touch()
        released.touch()
        line = next(line for line in lines if line.startswith("studio: serving "))
        url = re.search(r"http://\S+", line).group(0)
        assert url.startswith(f"http://127.0.0.1:{port}/?token="), line
        token = url.split("?token=", 1)[1]
        folder = re.search(r"recording to (\S+?);", line).group(1)
        assert folder.startswith("sessions/"), line
        # the page, with its key; without it, refused (the README: open that address, not a bare one)
        with urllib.request.urlopen(url, timeout=30) as page:
            assert page.status == 200 and b"<html" in page.read().lower()
        with pytest.raises(urllib.error.HTTPError) as bare:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=30)
        assert bare.value.code == 401
        # the API, as the page calls it (its origin, its key)
        request = urllib.request.Request(
            f"http://127.0.0.1:{api_port}/api/status?token={token}", headers={"Origin": f"http://127.0.0.1:{port}"}
        )
        with urllib.request.urlopen(request, timeout=30) as answer:
            assert answer.status == 200
            status = json.loads(answer.read())
        assert status["session"] == Path(folder).name and status["running"] and status["error"] is None, status
        # --open handed the browser the printed address, key and all
        deadline = time.monotonic() + 15
        while not opened.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        if not opened.exists():
            problems.append("`make serve` (--open) opened no browser (BROWSER was set)")
        elif opened.read_text().split() != [url]:
            problems.append(f"--open opened {opened.read_text().split()}, not the printed address {url}")
        # Ctrl-C: SIGINT to the whole foreground process group (make, studio and studio's children)
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=60)
        reader.join(timeout=10)
    finally:
        released.touch()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    output = "".join(lines)
    # make itself dies of the SIGINT (-2) once studio has finished; studio's own failure shows as make's error
    if proc.returncode not in (0, -signal.SIGINT) or re.search(r"^make(\[\d+\])?: \*\*\*", output, re.M):
        problems.append(f"`make serve` ended with {proc.returncode} after Ctrl-C")
    if "Traceback" in output:
        problems.append("Ctrl-C on `make serve` printed a traceback")
    session_json = clone["folder"] / folder / "session.json"
    session = json.loads(session_json.read_text()) if session_json.exists() else {}
    if session.get("status") != "complete" or session.get("git_sha") != clone["head"] or not session.get("steps"):
        problems.append(f"after Ctrl-C, {folder} is not a complete recorded session of {clone['head'][:12]}: {session}")
    assert not problems, "\n".join(["`make serve` on a fresh clone:", *problems, "its output:", output])


def test_make_simulate_tiny(clone):
    """`make simulate`, tiny (SIMULATE_FLAGS after the written flags): the curves where the README says."""
    _outputs_are_named(clone, "make simulate")
    tiny = CHECKS["make simulate"]["tiny"]
    dry = _dry_run(clone, "simulate", tiny)
    assert "--steps 7000 --seeds 5" in dry, dry  # the written command, with the tiny flags after it
    result = _make(clone, "simulate", tiny, timeout=300)
    assert result.returncode == 0, f"`make simulate` (tiny) failed:\n{result.stdout[-2000:]}\n{result.stderr[-3000:]}"
    for path in CHECKS["make simulate"]["outputs"]:
        written = clone["folder"] / path
        assert written.exists(), f"`make simulate` did not write {path}:\n{result.stdout[-2000:]}"
        assert written.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", path
    summary = json.loads((clone["folder"] / "runs/pendulum_dcoach/summary.json").read_text())
    assert summary["steps"] == 30 and summary["seeds"] == [0], summary


def test_make_docs(clone):
    """`make docs`: the site in build/site, opened at build/site/index.html."""
    _outputs_are_named(clone, "make docs")
    result = _make(clone, "docs", timeout=300)
    assert result.returncode == 0, f"`make docs` failed:\n{result.stdout[-2000:]}\n{result.stderr[-3000:]}"
    for path in CHECKS["make docs"]["outputs"]:
        assert (clone["folder"] / path).is_file(), f"`make docs` did not write {path}"
    assert "Installing" not in result.stdout and "pip install" not in result.stdout, "`make docs` reinstalled the .venv"
