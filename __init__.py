"""The AIM2PC Blender extension's entry point.

Blender loads the root of the extension zip as the add-on package; the add-on
itself lives in ``aim2pc_addon/`` and the torch engine beside it in
``engine/``. Nothing here runs outside Blender.
"""
from .aim2pc_addon import register, unregister  # noqa: F401
