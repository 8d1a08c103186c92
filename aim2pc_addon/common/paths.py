"""Output folders that work in a saved and an unsaved file alike.

An empty folder setting means ``NAME/`` beside the saved .blend file; in an unsaved file (where ``//`` has
nothing to be relative to, and Blender warns each time it is read) it means ``NAME`` in the extension's
user folder, or in the system's temporary folder when the add-on runs outside an extension. A folder the
user gives relative to an unsaved file (``//out/``) goes to the same place (``out`` there). The status line names the folder chosen.
"""
from __future__ import annotations

import os
import tempfile

import bpy

from . import bridge

OUTPUT_FOLDER_RULE = "{name}/ beside the .blend file, or in the extension's user folder while the file is unsaved"


def scratch_folder(name: str) -> str:
    """``name`` in the extension's user folder (outside an extension: the system's temporary folder)."""
    if bridge.IS_EXTENSION:
        try:
            return os.path.normpath(bpy.utils.extension_path_user(bridge.ADDON_ID, path=name, create=True))
        except Exception:  # noqa: BLE001 - an unusual install: the temporary folder still works
            pass
    return os.path.join(tempfile.gettempdir(), name)


def output_folder(path: str, name: str) -> str:
    """The absolute folder for a folder setting (see the module docstring)."""
    path = path.strip()
    saved = bool(bpy.data.filepath)
    if not path:
        return os.path.join(os.path.dirname(bpy.data.filepath), name) if saved else scratch_folder(name)
    if path.startswith("//") and not saved:
        relative = path[2:].strip("/\\")
        return scratch_folder(os.path.normpath(relative) if relative else name)
    return os.path.normpath(bpy.path.abspath(path))
