"""A newcomer's check: every `studio ...` command written in the README and the docs' code blocks
parses as written (the flags exist, their values have the right types), and every `make` target
the README names exists. A renamed or removed flag then fails here, not on a reader's first try."""

import contextlib
import io
import re
import shlex
from pathlib import Path

import pytest

from studio.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def _commands():
    for page in PAGES:
        for block in re.findall(r"```[a-z]*\n(.*?)```", page.read_text(), re.S):
            for line in block.splitlines():
                line = line.split(" #")[0].strip()
                found = re.match(r"^(?:\$ )?(?:(?:\.venv/bin/|nice -n \d+ )*)studio (.*)$", line)
                if found and not line.endswith("\\"):
                    # [--flag VALUE] marks an optional part: it must parse too
                    yield page.relative_to(ROOT), re.sub(r"\[([^\]]*)\]", r"\1", found.group(1))


COMMANDS = list(_commands())


def test_the_docs_show_commands():
    assert len(COMMANDS) >= 20


@pytest.mark.parametrize("page, command", COMMANDS, ids=[f"{p}: {c[:40]}" for p, c in COMMANDS])
def test_a_documented_command_parses_as_written(page, command):
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            build_parser().parse_args(shlex.split(command))
    except SystemExit as exc:
        assert not exc.code, f"{page}: `studio {command}`: {err.getvalue().strip()}"


def test_the_make_targets_the_readme_names_exist():
    targets = set(re.findall(r"^([a-z][a-z-]*):", (ROOT / "Makefile").read_text(), re.M))
    named = set(re.findall(r"`make ([a-z][a-z-]*)`", (ROOT / "README.md").read_text()))
    named |= set(re.findall(r"^make ([a-z][a-z-]*)", (ROOT / "README.md").read_text(), re.M))
    assert named and named <= targets, named - targets
