"""``python -m engine COMMAND``: one module per command (``engine/cli/COMMAND.py``: ``HELP``,
``add_arguments(parser)``, ``run(args)``), none importing torch until it runs, so that ``--help`` is quick.

Bad input ends with one line on stderr naming the input and the fix, exit
status 2, and nothing written; a setting's is named by its flag.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from ..errors import EngineError
from ..settings import SettingError

COMMANDS = {"reconstruct": "reconstruct", "prepare": "prepare", "train": "train", "evaluate": "evaluate",
            "train-roof": "train_roof", "segment": "segment", "batch": "batch"}
def add_settings(parser: argparse.ArgumentParser, settings_class, *names: str) -> None:
    """Flags for the named fields of a settings dataclass (engine.settings), from their records."""
    for name in names:
        item = settings_class.__dataclass_fields__[name]
        record = item.metadata["setting"]
        assert record.flag == "--" + name.replace("_", "-"), (name, record.flag)  # flag_for below relies on it
        parser.add_argument(record.flag, default=item.default, help=record.help, **record.arguments)


def settings_from(args, settings_class, *names: str, **values):
    """A settings dataclass from the parsed flags of ``names`` and ``values``."""
    return settings_class(**{name: getattr(args, name) for name in names}, **values)


class ProgressBar:
    """A library call's ``progress(done, total, note=None)`` shown as a tqdm bar, made at the first report (so
    that an input refused before any leaves its one error line alone); a note is written above the bar."""

    def __init__(self, **options):
        self.options, self.bar = options, None

    def __call__(self, done: int, total: int, note: str | None = None) -> None:
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, **self.options)
        self.bar.total = total
        if note:
            self.bar.write(note)
        self.bar.update(done - self.bar.n)

    def __enter__(self):
        return self

    def __exit__(self, *exception) -> None:
        if self.bar is not None:
            self.bar.close()


def flag_for(setting: str) -> str:
    return "--" + setting.replace("_", "-")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m engine", description="AIM2PC: aerial image to building point cloud")
    commands = parser.add_subparsers(dest="command", required=True)
    modules = {name: importlib.import_module(f".{module}", __name__) for name, module in COMMANDS.items()}
    for name, module in modules.items():
        module.add_arguments(commands.add_parser(name, help=module.HELP, description=module.HELP))
    args = parser.parse_args(argv)

    def run() -> int:
        try:
            return modules[args.command].run(args)
        except SettingError as error:
            raise EngineError(error.named(flag_for(error.setting))) from None

    return exit_status(run, EngineError, "interrupted")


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
