"""The Building Heights sub-panel: the active building's heights, their source and uncertainty, and the
button that sets them."""
from __future__ import annotations

import bpy

from ..common.heights import SOURCE_WORDS, carries_heights
from ..common.ui import SubPanel, draw_wrapped, idle_column



def metres(obj, key: str, sigma_key: str) -> str:
    sigma = obj.get(sigma_key)
    return f"{obj[key]:.2f} m" + (f" ± {sigma:.2f}" if sigma is not None else "")


class AIM2PC_PT_building_heights(SubPanel, bpy.types.Panel):
    bl_idname = "AIM2PC_PT_building_heights"
    bl_label = "Building Heights"

    def draw(self, context):
        obj = context.active_object
        column = idle_column(self.layout)
        if not carries_heights(obj):
            draw_wrapped(column, "Select a building that AIM2PC built at true size (Import City Block, or "
                                 "Reconstruct with True Size)", 40, "INFO")
            return
        column.label(text=obj.get("aim2pc_id") or obj.name, icon="HOME")
        column.label(text=f"Eave: {metres(obj, 'aim2pc_eave_height', 'aim2pc_eave_sigma')}")
        column.label(text=f"Top: {metres(obj, 'aim2pc_top_height', 'aim2pc_top_sigma')}")
        if obj.get("aim2pc_base_height"):
            column.label(text=f"Walls start: {obj['aim2pc_base_height']:.2f} m")
        source = str(obj.get("aim2pc_height_source", "unknown"))
        cues = f" ({obj['aim2pc_height_cues']})" if obj.get("aim2pc_height_cues") else ""
        column.label(text=f"From: {SOURCE_WORDS.get(source, source)}{cues}")
        if obj.get("aim2pc_base_altitude") is not None:
            column.label(text=f"Ground: {obj['aim2pc_base_altitude']:.2f} m altitude")
        if obj.get("aim2pc_height_reason"):
            draw_wrapped(column, f"Not measured: {obj['aim2pc_height_reason']}", 40, "ERROR")
        column.operator("aim2pc.set_heights", icon="EMPTY_SINGLE_ARROW")
        column.operator("aim2pc.heights_from_selected", icon="SELECT_SET")
