"""One module per `studio` command: each builds its parser (``add_parser(sub)``, which sets ``run``) and
holds the run function that turns the parsed flags into a call of the module that does the work.

``COMMANDS`` lists them in the order of ``studio --help``. Importing a command module loads no torch:
the heavy imports sit inside the run functions.
"""

COMMANDS = (
    "simulate",
    "pretrain",
    "sweep",
    "report",
    "serve",
    "teach",
    "sessions",
    "export",
    "study",
    "replay",
    "eval",
    "check",
    "calibrate",
)
