"""What the command modules share: flags from the settings' records, and the progress bar the library's
callbacks draw."""
from __future__ import annotations

import argparse
import os
from contextlib import contextmanager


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


def add_pixel_budget(parser: argparse.ArgumentParser) -> None:
    """Every command's --max-pixels: the pixel budget of the images it reads (engine.core.imaging.pixel_budget)."""
    from ..core.imaging import MAX_PIXELS, MAX_PIXELS_VARIABLE

    def pixels(text: str) -> int:
        if not text.isdigit() or int(text) < 1:
            raise argparse.ArgumentTypeError(f"{text!r} is not a positive whole number of pixels")
        return int(text)

    parser.add_argument("--max-pixels", type=pixels, help=f"the most pixels an image may have (default "
                        f"{MAX_PIXELS:,}, or the environment's {MAX_PIXELS_VARIABLE}); each needs about 8 bytes")


@contextmanager
def pixel_budget_of(args):
    """The command's --max-pixels as the environment's budget while it runs (its worker processes inherit it)."""
    from ..core.imaging import MAX_PIXELS_VARIABLE

    if getattr(args, "max_pixels", None) is None:
        yield
        return
    before = os.environ.get(MAX_PIXELS_VARIABLE)
    os.environ[MAX_PIXELS_VARIABLE] = str(args.max_pixels)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(MAX_PIXELS_VARIABLE)
        else:
            os.environ[MAX_PIXELS_VARIABLE] = before
