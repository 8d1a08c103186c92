"""AIM2PC in Blender: reconstruct a building's point cloud from one aerial image.

The torch engine (``engine/``, found through ``bridge``) runs on a background
thread (``jobs``); the result is built into the scene on the main thread
(``scene``). Registration is one list of classes plus the scene settings, the
module search paths for the engine's packages and a file-load handler, all of
which ``unregister`` removes again.
"""
from __future__ import annotations

import bpy
from bpy.app.handlers import persistent

from . import block, bridge, dataset, deps, jobs, operators, panels, preferences, properties, scene  # noqa: F401
from .datagen import operators as datagen_operators

CLASSES = (*properties.CLASSES, *preferences.CLASSES, *operators.CLASSES, *datagen_operators.CLASSES,
           *panels.CLASSES, *block.CLASSES)


@persistent
def _cancel_on_load(*_args) -> None:
    """A new file is loading: stop any job and drop its result (it belongs to the old file)."""
    if jobs.busy():
        jobs.shutdown()
        jobs.set_status("WARNING", "The running AIM2PC job was cancelled because another file was opened")


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    properties.register()
    block.register()
    deps.apply_paths()
    bpy.app.handlers.load_pre.append(_cancel_on_load)


def unregister() -> None:
    jobs.shutdown()
    jobs.set_status("INFO", "")
    if _cancel_on_load in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.remove(_cancel_on_load)
    deps.remove_paths()
    block.unregister()
    properties.unregister()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
