"""The flag reference, reference/flags.md, written from `studio`'s own argparse parsers.

The parsers are built the way `studio` builds them (``studio.cli.build_parser``), so most flags' help
is their config field's docstring in studio/core/config.py (``studio.core.flags``). Nothing here is typed by
hand: a new flag, a changed default or a reworded docstring shows up in the next build.

As a mkdocs hook (``hooks: [docs/gen_flags.py]`` in mkdocs.yml) it adds the page to every build
without writing into docs/. As a script it prints the page, or writes it to a file::

    python docs/gen_flags.py [OUT.md]
"""

from __future__ import annotations

import argparse
import html
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

PAGE = "reference/flags.md"


@dataclass
class Command:
    """One parser of the `studio` tree: ``studio``, ``studio serve``, ``studio study init``, ..."""

    path: tuple[str, ...]
    parser: argparse.ArgumentParser
    summary: str = ""
    """The one line the parent's --help shows for it."""
    children: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        return " ".join(self.path)

    @property
    def anchor(self) -> str:
        return "-".join(self.path)


def commands(parser: argparse.ArgumentParser | None = None, path: tuple[str, ...] = ("studio",), summary: str = "") -> list[Command]:
    """Every parser under ``parser`` (default: the `studio` command's), depth first, in --help order."""
    if parser is None:
        from studio.cli import build_parser

        parser = build_parser()
    here = Command(path, parser, summary)
    found = [here]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            summaries = {choice.dest: choice.help or "" for choice in action._choices_actions}
            for name, child in action.choices.items():
                here.children.append(name)
                found += commands(child, path + (name,), summaries.get(name, ""))
    return found


def help_text(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    """The action's help as `--help` prints it (the formatter's default added, %(...)s filled in), on one line."""
    if not action.help or action.help == argparse.SUPPRESS:
        return ""
    return " ".join(parser._get_formatter()._expand_help(action).split())


def invocation(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    """How --help names the action: "--env ENV", "-h, --help", "RUN_DIR"."""
    return parser._get_formatter()._format_action_invocation(action)


def stated_default(helped: str) -> str | None:
    """What a help that ends in "(default: X)" states, X; None for any other help."""
    start = helped.rfind("(default: ")
    if start < 0 or not helped.endswith(")"):
        return None
    depth = 0
    for at, char in enumerate(helped[start:], start):
        depth += {"(": 1, ")": -1}.get(char, 0)
        if depth == 0:  # the parenthesis closes here: it must be the help's last character
            return helped[start + len("(default: ") : at] if at == len(helped) - 1 else None
    return None


def default_text(action: argparse.Action, helped: str) -> str:
    """The default, as the help states it where it does ("1000; pendulum 5000"), else argparse's."""
    stated = stated_default(helped)
    if stated is not None:
        return stated
    if isinstance(action, (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)):
        return ""
    if isinstance(action, argparse._StoreTrueAction):
        return "off"
    if action.default in (None, argparse.SUPPRESS) or action.default == []:
        return ""
    return str(action.default)


def text(value: str) -> str:
    """Plain text for a Markdown table cell: shown as written, nothing read as markup."""
    value = html.escape(value, quote=False)
    return re.sub(r"([\\`*_\[\]|#])", r"\\\1", value)


def code(value: str) -> str:
    """A code span for a table cell (argparse's names never hold a backtick)."""
    return "`" + value.replace("|", "\\|") + "`"


def flag_cell(invocation: str) -> str:
    """ "--env ENV" as two code spans that never break inside (reference/flags.css), "-h, --help" as two."""
    names = []
    for name in invocation.split(", "):
        parts = name.split(" ", 1)
        names.append(" ".join(code(part) + "{.flag}" for part in parts))
    return ", ".join(names)


def rows(parser: argparse.ArgumentParser, actions: list[argparse.Action]) -> list[str]:
    out = ["| flag | default | help |", "|---|---|---|"]
    for action in actions:
        helped = help_text(parser, action)
        out.append(f"| {flag_cell(invocation(parser, action))} | {text(default_text(action, helped))} | {text(helped)} |")
    return out


def section(command: Command) -> list[str]:
    parser = command.parser
    level = "##" if len(command.path) <= 2 else "###"
    lines = [f"{level} {command.name} {{#{command.anchor}}}", ""]
    about = parser.description or command.summary
    if about:
        lines += [text(" ".join(about.split())), ""]
    if command.children:
        lines += ["Its subcommands: " + ", ".join(f"[{name}](#{command.anchor}-{name})" for name in command.children) + ".", ""]
    for group in parser._action_groups:
        actions = [a for a in group._group_actions if not isinstance(a, argparse._SubParsersAction)]
        if not actions:
            continue
        lines += [f"**{text(group.title or 'options')}**", "", *rows(parser, actions), ""]
    return lines


def render() -> str:
    """The whole page, Markdown."""
    found = commands()
    lines = [
        "# Flag reference",
        "",
        "Every `studio` command and its flags, written at each docs build from the parsers that `studio` itself "
        "builds: the help below is what `studio COMMAND --help` prints, and most of it is the docstring of a "
        "field in `studio/core/config.py`. Where a default differs per task, the help lists each task's value "
        '("default: 1000; pendulum 5000": 1000 for any env not named).',
        "",
        "Commands: " + ", ".join(f"[{c.name}](#{c.anchor})" for c in found[1:] if len(c.path) == 2) + ".",
        "",
    ]
    for command in found:
        lines += section(command)
    return "\n".join(lines).rstrip() + "\n"


def on_files(files, config):
    """mkdocs hook: add the generated page to the build (replacing a file of that name, if any)."""
    from mkdocs.structure.files import File

    existing = files.get_file_from_path(PAGE)
    if existing is not None:
        files.remove(existing)
    files.append(File.generated(config, PAGE, content=render()))
    return files


if __name__ == "__main__":
    page = render()
    if len(sys.argv) > 1:
        Path(sys.argv[1]).write_text(page, encoding="utf-8")
    else:
        sys.stdout.write(page)
