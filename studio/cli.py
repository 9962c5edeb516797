"""The `studio` command: one entry point, one subcommand per job.

Each command lives in its own module under studio/commands/ (``add_parser(sub)`` builds its flags and
sets the ``run`` function); this module builds the top-level parser, registers the commands, and
dispatches. Bad input (unknown env, wrong flag value) prints ``studio: error: ...`` and exits with code 2.

The flags that set a config field are built from the typed configs (``studio.core.flags``): their help
is the field's docstring in studio/core/config.py, their default the field's (or each task's, from
``TASK_DEFAULTS``), their type its annotation, and the config is built back from the parsed values
(``flags.build``). Only a command's own options (--out, --quiet, --seeds as a count, --world-model,
ports, ...) are written by hand, in the command's module. Why an argparse builder rather than
``tyro.cli(Config)``: tyro is not installed (a new dependency), and it derives flag names from the
nested field paths (``--teacher.decay``) with its own error messages, while scripts, tests and
benchmarks call the existing names (--lambda, --policy-lr, --feedback-buffer) and match the existing
argparse errors; a builder over ``dataclasses.fields`` keeps both and still reads the help from the configs.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from studio.commands import COMMANDS
from studio.core.errors import StudioError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="studio",
        description="Teach an agent to control a system from camera frames by correcting it now and then "
        "(D-COACH with an LSTM world model, Perez-Dattari et al. 2020).",
    )
    from studio import __version__

    parser.add_argument("--version", action="version", version=f"studio {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f"studio.commands.{name}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("XDG_RUNTIME_DIR", "/tmp")  # pygame warns without it on a headless machine
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # serve --study tells typed flags from defaults
    try:
        return args.run(args)
    except StudioError as exc:
        print(f"studio: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("studio: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
