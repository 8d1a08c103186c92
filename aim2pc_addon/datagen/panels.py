"""The datagen sub-panels: Training Data (export selected meshes) and Generate Dataset."""
from __future__ import annotations

import bpy

from ..common.ui import SubPanel, draw_props, idle_column


class AIM2PC_PT_training_data(SubPanel, bpy.types.Panel):
    bl_idname = "AIM2PC_PT_training_data"
    bl_label = "Training Data"

    def draw(self, context):
        layout, settings = self.layout, context.scene.aim2pc
        layout.label(text="Selected building meshes, rendered from above:")
        draw_props(layout, settings, "export_folder", "export_gsd", "export_margin", "export_samples", "export_points")
        layout.operator("aim2pc.export_dataset", icon="RENDER_STILL")
        layout.label(text="Then: python -m engine prepare --source <folder>")


class AIM2PC_PT_generate_dataset(SubPanel, bpy.types.Panel):
    bl_idname = "AIM2PC_PT_generate_dataset"
    bl_label = "Generate Dataset"

    def draw(self, context):
        layout, settings = self.layout, context.scene.aim2pc
        column = idle_column(layout)
        column.label(text="Procedural buildings, rendered headless:")
        draw_props(column, settings, "generate_folder", "generate_count", "generate_seed", "generate_workers",
                   "generate_roofs")
        draw_props(column.row(align=True), settings, "generate_gsd_min", "generate_gsd_max")
        draw_props(column, settings, "generate_points", "generate_samples")
        column.operator("aim2pc.generate_dataset", icon="MOD_BUILD")
        layout.label(text="Progress and Cancel show above")
