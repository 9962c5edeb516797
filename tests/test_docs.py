"""The docs site: it builds with --strict, a broken link fails that build, and the generated flag
reference names every option of every `studio` command (so a flag cannot go missing from it)."""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FLAGS_PAGE = Path("reference") / "flags.html"


def build(config: Path, site: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(config), "--site-dir", str(site)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    done = build(ROOT / "mkdocs.yml", out)
    assert done.returncode == 0, done.stdout + done.stderr
    return out


def test_the_site_builds_strictly(site):
    for page in (
        "index.html",
        "guides/teaching.html",
        "guides/custom-env.html",
        "method.html",
        "design.html",
        "security.html",
        "results.html",
        "history/index.html",
        str(FLAGS_PAGE),
    ):
        assert (site / page).is_file(), page
    assert not (site / "screenshot.py").exists() and not (site / "gen_flags.py").exists()


def test_a_broken_link_fails_the_strict_build(tmp_path):
    shutil.copytree(ROOT / "docs", tmp_path / "docs", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "mkdocs.yml", tmp_path / "mkdocs.yml")
    page = tmp_path / "docs" / "index.md"
    text = page.read_text(encoding="utf-8")
    assert "(guides/teaching.md)" in text
    page.write_text(text.replace("(guides/teaching.md)", "(guides/no-such-page.md)", 1), encoding="utf-8")
    done = build(tmp_path / "mkdocs.yml", tmp_path / "site")
    assert done.returncode != 0
    assert "no-such-page.md" in done.stdout + done.stderr


def parsers(parser: argparse.ArgumentParser, path: tuple[str, ...] = ("studio",)):
    """(path, parser) for `studio` and every subcommand under it, found independently of docs/gen_flags.py."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield from parsers(child, path + (name,))


def test_the_flag_reference_names_every_option_of_every_command(site):
    from studio.cli import build_parser

    page = (site / FLAGS_PAGE).read_text(encoding="utf-8")
    # split the page at its command headings: <h2 id="studio-serve">, <h3 id="studio-study-init">
    starts = {m.group(1): m.start() for m in re.finditer(r'<h[23] id="(studio[a-z0-9-]*)"', page)}
    ends = sorted(starts.values()) + [len(page)]
    sections = {anchor: page[start : ends[ends.index(start) + 1]] for anchor, start in starts.items()}
    commands = list(parsers(build_parser()))
    assert len(commands) > 12  # studio, its 11 commands, study's actions
    missing = []
    for path, parser in commands:
        anchor = "-".join(path)
        if anchor not in sections:
            missing.append(f"{' '.join(path)}: no section")
            continue
        # each row's first cell: the flag's names and its value's, one code span each
        first_cells = re.findall(r"<tr>\s*<td>(.*?)</td>", sections[anchor], flags=re.S)
        named = {span for cell in first_cells for span in re.findall(r"<code[^>]*>(.*?)</code>", cell)}
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                continue
            for name in action.option_strings or [action.metavar or action.dest]:
                if name not in named:
                    missing.append(f"{' '.join(path)}: {name}")
    assert not missing, "missing from the flag reference: " + ", ".join(missing)
