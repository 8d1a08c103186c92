"""Set Building Heights: the selected buildings' eave and top in metres, their meshes moved onto them."""
from __future__ import annotations

import bpy
from bpy.props import FloatProperty

from ..common import bridge
from ..common.errors import error_text
from ..common.heights import READING_PROPERTIES, move_mesh_heights, picked_buildings, same_building


def chosen_buildings(context) -> list:
    """The selected (and active) objects that carry heights, with their other objects of the same building."""
    found = []
    for obj in picked_buildings(context):
        found += [other for other in same_building(obj) if other not in found]
    return found


def carried(heights_module, obj):
    """The engine's Heights of what ``obj`` carries."""
    return heights_module.Heights(eave=float(obj["aim2pc_eave_height"]), ridge=float(obj["aim2pc_top_height"]),
                                  base=float(obj.get("aim2pc_base_height", 0.0)),
                                  source=str(obj.get("aim2pc_height_source", "unknown")))


class AIM2PC_OT_set_heights(bpy.types.Operator):
    """Give the selected buildings this eave and top height: walls stretched from their base to the eave, \
roofs from the eave to the top (planar faces stay planar), the source becomes "user\""""

    bl_idname = "aim2pc.set_heights"
    bl_label = "Set Building Heights"
    bl_options = {"REGISTER", "UNDO"}

    eave_height: FloatProperty(name="Eave Height", default=6.0, min=0.01, soft_max=100.0, unit="LENGTH",
                               description="Where the walls meet the roof, metres above the ground")
    top_height: FloatProperty(name="Top Height", default=9.0, min=0.01, soft_max=150.0, unit="LENGTH",
                              description="The roof's highest point, metres above the ground (a flat roof "
                                          "stays flat at the eave)")

    @classmethod
    def poll(cls, context):
        if picked_buildings(context):
            return True
        cls.poll_message_set("Select a building that AIM2PC built at true size (a joined block has no heights "
                             "per building: import it with Objects set to Per Building)")
        return False

    def invoke(self, context, event):
        shown = picked_buildings(context)[0]
        self.eave_height, self.top_height = shown["aim2pc_eave_height"], shown["aim2pc_top_height"]
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        buildings = chosen_buildings(context)  # poll: at least one
        heights = bridge.engine("heights.rule")
        planned = []  # every building checked before any changes, so a refusal leaves all as they were
        for obj in buildings:
            old = carried(heights, obj)
            try:
                planned.append((obj, old, heights.edited_heights(old, self.eave_height, self.top_height)))
            except Exception as error:  # noqa: BLE001 - the engine's EngineError, as one line
                self.report({"ERROR"}, f"{obj.name}: {error_text(error)}")
                return {"CANCELLED"}
        moved = set()
        for obj, old, new in planned:
            if obj.data.name not in moved:  # a mesh shared by two objects (a cloud and its surface) moves once
                move_mesh_heights(obj.data, lambda z, on_roof, old=old, new=new: heights.rescaled_z(
                    z, old, new, on_roof))
                moved.add(obj.data.name)
            obj["aim2pc_eave_height"], obj["aim2pc_top_height"] = new.eave, new.ridge
            obj["aim2pc_height_source"] = "user"
            for key in READING_PROPERTIES:
                if key in obj:
                    del obj[key]
        names = sorted({obj.get("aim2pc_id") or obj.name for obj, _, _ in planned})
        self.report({"INFO"}, f"Set {len(names)} building(s) to eave {planned[0][2].eave:.2f} m, top "
                              f"{planned[0][2].ridge:.2f} m: {', '.join(names[:5])}{' …' if len(names) > 5 else ''}")
        return {"FINISHED"}
