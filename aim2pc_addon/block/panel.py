"""The City Block sub-panel and its inputs (``scene.aim2pc_block``), passed to Import City Block."""
from __future__ import annotations

import bpy
from bpy.props import EnumProperty, FloatProperty, IntProperty, StringProperty

from ..common.georef import read_georeference
from ..common.paths import OUTPUT_FOLDER_RULE
from ..common.ui import SubPanel, idle_column
from .operators import GEOMETRIES, MERGE_MODES, OUTPUT_NAME

# The operator's inputs, in the panel's order; the button passes each on.
FIELDS = ("image", "footprints", "directory", "geometry", "merge", "id_field", "height_field", "levels_field",
          "eave_height", "points", "limit", "checkpoint")


class AIM2PCBlockSettings(bpy.types.PropertyGroup):
    """The panel's block inputs (``scene.aim2pc_block``); the button passes them to the operator."""

    image: StringProperty(name="Orthophoto", subtype="FILE_PATH",
                          description="A GeoTIFF, or a PNG/JPEG with its world file")
    footprints: StringProperty(name="Footprints", subtype="FILE_PATH", description="Building footprints (GeoJSON)")
    directory: StringProperty(name="Output Folder", subtype="DIR_PATH", default="",
                              description=f"Empty: {OUTPUT_FOLDER_RULE.format(name=OUTPUT_NAME)}")
    geometry: EnumProperty(name="Geometry", items=GEOMETRIES, default="SOLID")
    id_field: StringProperty(name="Id Field", description="Footprint property naming each building (empty: the id)")
    height_field: StringProperty(name="Height Field", default="height",
                                 description="Footprint property with the building's height in metres")
    levels_field: StringProperty(name="Levels Field", default="building:levels",
                                 description="Footprint property with the number of storeys")
    eave_height: FloatProperty(name="Eave Height", default=0.0, min=0.0, unit="LENGTH",
                               description="0: from the footprints' attributes or the default")
    points: IntProperty(name="Points", default=10000, min=16, max=200000)
    merge: EnumProperty(name="Objects", items=MERGE_MODES, default="AUTO")
    limit: IntProperty(name="Limit", default=0, min=0, description="The first N footprints only (0: all)")
    checkpoint: StringProperty(name="Checkpoint", subtype="FILE_PATH", description="Empty: the bundled model")


class AIM2PC_PT_city_block(SubPanel, bpy.types.Panel):
    bl_idname = "AIM2PC_PT_city_block"
    bl_label = "City Block"

    def draw(self, context):
        settings = context.scene.aim2pc_block
        column = idle_column(self.layout)
        for name in FIELDS:
            column.prop(settings, name)
        georeference = read_georeference(context.scene)
        if georeference.crs is not None:
            x, y = georeference.origin or (0.0, 0.0)
            column.label(text=f"Scene: {georeference.crs}, origin {x:.0f} {y:.0f}", icon="WORLD")
        operator = column.operator("aim2pc.import_block", icon="OUTLINER_COLLECTION")
        for name in FIELDS:
            setattr(operator, name, getattr(settings, name))
