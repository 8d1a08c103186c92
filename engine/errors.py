"""The one error type the engine raises for bad input.

Its message is a single line that names the input and the fix; the command
line prints it without a traceback and exits non-zero.
"""


class EngineError(Exception):
    """Bad input or a failed step, described in one user-facing line."""


class Cancelled(Exception):
    """The caller cancelled the reconstruction between two steps (diffusion steps, buildings)."""
