"""The AIM2PC Blender extension's entry point.

Blender loads the root of the extension zip as the add-on package; the add-on
itself lives in ``aim2pc_addon/`` and the torch engine beside it in
``engine/``. Nothing here runs outside Blender.
"""
# Blender imports this folder as a package. pytest (which sets up the folder as a test package) imports this
# file on its own where the checkout's folder name is no Python identifier (a clone of AIM2PC-for-Blender).
if __package__:
    from .aim2pc_addon import register, unregister  # noqa: F401
