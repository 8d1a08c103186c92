"""``python -m engine COMMAND`` (``aim2pc COMMAND`` after ``pip install .``): one module per command
(``engine/cli/COMMAND.py``: ``HELP``, ``add_arguments(parser)``, ``run(args)``), none importing torch until it
runs, so that ``--help`` is quick.

Bad input ends with one line on stderr naming the input and the fix, exit
status 2, and nothing written; a setting's is named by its flag.
"""
from __future__ import annotations

import argparse
import sys

from ..errors import EngineError
from ..settings import SettingError
from . import batch, evaluate, prepare, reconstruct, segment, train, train_presence, train_roof
from .common import add_pixel_budget, flag_for, pixel_budget_of

COMMANDS = {"reconstruct": reconstruct, "prepare": prepare, "train": train, "evaluate": evaluate,
            "train-roof": train_roof, "train-presence": train_presence, "segment": segment, "batch": batch}


class Parser(argparse.ArgumentParser):
    """argparse's parser whose usage errors are one line, like every other refusal (its usage is in --help)."""

    def error(self, message):
        self.exit(2, f"error: {message} (see {self.prog} --help)\n")


def main(argv=None, prog: str = "python -m engine") -> int:
    parser = Parser(prog=prog, description="AIM2PC: aerial image to building point cloud")
    commands = parser.add_subparsers(dest="command", required=True)
    for name, module in COMMANDS.items():
        command = commands.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(command)
        add_pixel_budget(command)
    args = parser.parse_args(argv)

    def run() -> int:
        try:
            with pixel_budget_of(args):
                return COMMANDS[args.command].run(args)
        except SettingError as error:
            raise EngineError(error.named(flag_for(error.setting))) from None

    return exit_status(run, EngineError, "interrupted")


def aim2pc() -> int:
    """The ``aim2pc`` command that ``pip install .`` installs (pyproject.toml): ``python -m engine`` by its own name."""
    try:
        return main(prog="aim2pc")
    except KeyboardInterrupt:  # Ctrl-C before the command's own handling (parsing): as engine/__main__.py says it
        print("interrupted", file=sys.stderr)
        return 130


def exit_status(command, errors, interrupted: str) -> int:
    """``command()``'s exit status; one of ``errors`` (bad input, told in one line) ends it instead with that
    line on stderr and status 2, Ctrl-C with ``interrupted`` on stderr and status 130 (for this command line
    and the add-on's generator)."""
    try:
        return command()
    except errors as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(interrupted, file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
