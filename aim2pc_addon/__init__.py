"""AIM2PC in Blender: reconstruct a building's point cloud from one aerial image.

The add-on is laid out by feature: ``reconstruct`` (one image), ``block``
(Import City Block), ``heights`` (a building's heights, shown and set by
hand), ``datagen`` (training data), over ``common`` (the engine bridge and
its packages, jobs, preferences, the georeference). The
torch engine (``engine/``, found through ``common.bridge``) runs on a
background thread (``common.jobs``); results are built into the scene on the
main thread. Registration is the one list of classes below plus the scene
settings, the module search paths for the engine's packages and a file-load
handler, all of which ``unregister`` removes again.
"""
from __future__ import annotations

import bpy
from bpy.app.handlers import persistent
from bpy.props import PointerProperty

from .block import operators as block_operators, panel as block_panel
from .common import deps, jobs, operators as common_operators, preferences
from .datagen import operators as datagen_operators, panels as datagen_panels
from .heights import operators as heights_operators, panel as heights_panel
from .reconstruct import operators as reconstruct_operators, panels as reconstruct_panels, properties

# Property groups before the settings that point at them, the main panel before its sub-panels.
CLASSES = (
    properties.AIM2PCSettings,
    block_panel.AIM2PCBlockSettings,
    preferences.AIM2PCPreferences,
    preferences.AIM2PC_OT_install_dependencies,
    common_operators.AIM2PC_OT_finish_job,
    common_operators.AIM2PC_OT_report,
    common_operators.AIM2PC_OT_cancel,
    reconstruct_operators.AIM2PC_OT_reconstruct,
    block_operators.AIM2PC_OT_import_block,
    heights_operators.AIM2PC_OT_set_heights,
    heights_operators.AIM2PC_OT_heights_from_selected,
    datagen_operators.AIM2PC_OT_generate_dataset,
    datagen_operators.AIM2PC_OT_export_dataset,
    reconstruct_panels.AIM2PC_PT_reconstruct,
    datagen_panels.AIM2PC_PT_training_data,
    datagen_panels.AIM2PC_PT_generate_dataset,
    block_panel.AIM2PC_PT_city_block,
    heights_panel.AIM2PC_PT_building_heights,
)
# Scene properties: name -> the property group it holds.
SCENE_SETTINGS = {"aim2pc": properties.AIM2PCSettings, "aim2pc_block": block_panel.AIM2PCBlockSettings}


@persistent
def _cancel_on_load(*_args) -> None:
    """A new file is loading: stop any job and drop its result (it belongs to the old file)."""
    if jobs.busy():
        jobs.shutdown()
        jobs.set_status("WARNING", "The running AIM2PC job was cancelled because another file was opened")


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    for name, group in SCENE_SETTINGS.items():
        setattr(bpy.types.Scene, name, PointerProperty(type=group))
    deps.apply_paths()
    bpy.app.handlers.load_pre.append(_cancel_on_load)


def unregister() -> None:
    jobs.shutdown()
    jobs.set_status("INFO", "")
    if _cancel_on_load in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.remove(_cancel_on_load)
    deps.remove_paths()
    for name in SCENE_SETTINGS:
        if hasattr(bpy.types.Scene, name):
            delattr(bpy.types.Scene, name)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
