"""The City Block sub-panel and its inputs (``scene.aim2pc_block``), passed to Import City Block."""
from __future__ import annotations

import bpy

from ..common.georef import read_georeference
from ..common.surface import draw_surface_model
from ..common.ui import SubPanel, idle_column
from .operators import BlockInputs

# The operator's inputs, in the panel's order; the button passes each on.
FIELDS = ("image", "footprints", "directory", "geometry", "merge", "id_field", "height_field", "levels_field",
          "eave_height", "surface_model", "surface_kind", "terrain", "at_altitude", "sun_elevation", "sun_azimuth",
          "sun_date", "sun_time", "height_correction", "skip_edge", "points", "limit", "checkpoint")
SURFACE_FIELDS = ("surface_model", "surface_kind", "terrain", "at_altitude")


class AIM2PCBlockSettings(BlockInputs, bpy.types.PropertyGroup):
    """The panel's block inputs (``scene.aim2pc_block``); the button passes them to the operator."""


class AIM2PC_PT_city_block(SubPanel, bpy.types.Panel):
    bl_idname = "AIM2PC_PT_city_block"
    bl_label = "City Block"

    def draw(self, context):
        settings = context.scene.aim2pc_block
        column = idle_column(self.layout)
        for name in FIELDS:
            if name == "surface_model":
                draw_surface_model(column, settings)
            elif name not in SURFACE_FIELDS:
                column.prop(settings, name)
        georeference = read_georeference(context.scene)
        if georeference.crs is not None:
            x, y = georeference.origin or (0.0, 0.0)
            column.label(text=f"Scene: {georeference.crs}, origin {x:.0f} {y:.0f}", icon="WORLD")
        operator = column.operator("aim2pc.import_block", icon="OUTLINER_COLLECTION")
        for name in FIELDS:
            setattr(operator, name, getattr(settings, name))
