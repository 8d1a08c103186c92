"""The sampler steps a checkpoint can take, for the panel's Sampler Steps and the operator's check.

A checkpoint's configuration says which steps it can sample (``ModelConfig.supported_steps``): the
shipped refinement takes 1, or 0 for its start alone; what it takes when not told is the shipped pipeline's
scheduler settings (``engine/models/aim2pc/scheduler.json``), a checkpoint of one's own its configuration's.
Reading it needs the engine (torch), so it is read once per checkpoint file (path, size and modification
time) and only where the engine's packages are found. bpy-free.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

from ..common import bridge
from ..common.errors import FIELD_LABELS

OWN_STEPS = -1  # the panel's Sampler Steps: the checkpoint's own
MENU_SIZE = 8  # a checkpoint with at most this many step counts offers them in a menu, else a number field


@dataclass(frozen=True)
class CheckpointSteps:
    supported: range  # the step counts the checkpoint can sample
    own: int  # what it samples when not told (the shipped pipeline's scheduler settings, or its configuration's)

    @property
    def menu(self) -> bool:
        return len(self.supported) <= MENU_SIZE

    def describe(self) -> str:
        """'0 or 1', '0 to 50'."""
        low, high = self.supported.start, self.supported.stop - 1
        return f"{low} or {high}" if high == low + 1 else str(low) if high == low else f"{low} to {high}"


def step_label(steps: int) -> str:
    return "Start only (0)" if steps == 0 else "Refine (1)" if steps == 1 else f"{steps} Steps"


_read: dict = {}  # (path, size, mtime) -> CheckpointSteps, or None for a file the engine cannot read


def checkpoint_steps(checkpoint: str | None) -> CheckpointSteps | None:
    """The steps of ``checkpoint`` (None: the shipped pipeline's refinement); None when it cannot be read here
    (the engine then says why when it runs)."""
    try:
        checkpoints = bridge.engine("nets.checkpoints")
        errors = bridge.engine("errors")
    except ImportError:
        return None
    try:
        index = None if checkpoint else checkpoints.read_index()
        path = os.fspath(checkpoint or index.file("refinement"))
        status = os.stat(path)
    except (OSError, errors.EngineError):
        return None
    key = (path, status.st_size, status.st_mtime_ns)
    if key not in _read:
        try:
            config = bridge.engine("nets.config").ModelConfig.from_dict(checkpoints.read_checkpoint(path)["config"])
            own = config.sampler_steps if index is None else checkpoints.read_scheduler(index.file("scheduler")).steps
        except errors.EngineError:
            _read[key] = None
        else:
            _read[key] = CheckpointSteps(config.supported_steps, int(own))
    return _read[key]


def steps_problem(steps: int | None, available: CheckpointSteps | None) -> str:
    """'' when ``steps`` (None: the checkpoint's own) can be sampled, else one line naming the panel field."""
    if steps is None or available is None or steps in available.supported:
        return ""
    return (f"{FIELD_LABELS['steps']} {steps} is not supported by this checkpoint: it takes {available.describe()} "
            f"steps")
