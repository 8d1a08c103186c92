"""Where the add-on finds the engine and its own extension identity.

Installed, the extension is one package (``bl_ext.<repository>.aim2pc``) that
holds ``aim2pc_addon`` and ``engine`` side by side; run from the repository
(tests, scripts), ``aim2pc_addon`` and ``engine`` are top-level packages. The
engine is imported lazily, because it imports torch, which may be missing.
"""
from __future__ import annotations

import importlib

# This module is aim2pc_addon.common.bridge: the add-on package is one level up.
ADDON_PACKAGE = __package__.rpartition(".")[0]  # "bl_ext.user_default.aim2pc.aim2pc_addon" installed, else "aim2pc_addon"
ROOT_PACKAGE = ADDON_PACKAGE.rpartition(".")[0]  # "" when aim2pc_addon is top level
# The name Blender knows the add-on by: preferences' bl_idname and extension_path_user's package.
ADDON_ID = ROOT_PACKAGE or ADDON_PACKAGE
IS_EXTENSION = ROOT_PACKAGE.startswith("bl_ext.")
ENGINE_PACKAGE = f"{ROOT_PACKAGE}.engine" if ROOT_PACKAGE else "engine"


def engine(module: str):
    """The engine's ``module`` (for example "pipeline"); imports torch on first use."""
    return importlib.import_module(f"{ENGINE_PACKAGE}.{module}")
