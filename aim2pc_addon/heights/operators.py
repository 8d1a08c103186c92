"""Set Building Heights: the selected buildings' eave and top in metres, their meshes moved onto them.
Heights From Selected: the selected buildings' heights, as they stand, are known; the rest of their block is
read again through the engine's batch with them (``known_heights``: they calibrate the sun and give their
neighbours' fallback), on the background thread, and updated in place as one undo step."""
from __future__ import annotations

import json
import os
import traceback
from dataclasses import asdict, replace

import bpy
from bpy.props import FloatProperty

from ..block import scene as block_scene
from ..block.operators import REQUEST_KEY, BlockRequest, heights_note, run_block
from ..common import bridge, jobs
from ..common.errors import error_text
from ..common.heights import READING_PROPERTIES, move_mesh_heights, picked_buildings, same_building
from ..common.operators import JobOperator, announce, start_job

HEIGHTS_LABEL = "Reading heights from the selected buildings"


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


def block_of(obj):
    """The Import City Block collection ``obj`` belongs to (it keeps its import's settings), or None."""
    return next((collection for collection in obj.users_collection if REQUEST_KEY in collection), None)


def known_buildings(context) -> "tuple[object, dict]":
    """The block of the active (or first selected) building, and the heights of its selected buildings by id."""
    picked = [obj for obj in picked_buildings(context) if obj.get("aim2pc_id") and block_of(obj) is not None]
    if not picked:
        return None, {}
    block = block_of(picked[0])
    return block, {obj["aim2pc_id"]: {"eave_height": float(obj["aim2pc_eave_height"]),
                                      "top_height": float(obj["aim2pc_top_height"])}
                   for obj in picked if block_of(obj) == block}


class AIM2PC_OT_heights_from_selected(JobOperator, bpy.types.Operator):
    """The selected buildings' heights are right (set them first with Set Building Heights, or by their \
custom properties): read the rest of their block again with them, which calibrate the sun and give similar \
neighbours their heights (on a background thread; one undo step)"""

    bl_idname = "aim2pc.heights_from_selected"
    bl_label = "Heights From Selected"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if not super().poll(context):
            return False
        if known_buildings(context)[0] is not None:
            return True
        cls.poll_message_set("Select buildings of a block that Import City Block built Per Building")
        return False

    def request(self, context) -> "tuple[tuple | None, str]":
        block, known = known_buildings(context)
        if block is None:
            return None, "Select buildings of a block that Import City Block built Per Building"
        others = {obj.get("aim2pc_id") for obj in block.objects} - set(known) - {None}
        if not others:
            return None, (f"Every building of '{block.name}' is selected: leave unselected those to read again "
                          f"from the selected ones")
        imported = BlockRequest(**json.loads(block[REQUEST_KEY]))
        path = f"{os.path.normpath(imported.directory)}.known_heights.json"  # beside the batch's folder, not in it
        staged = f"{path}.partial"
        with open(staged, "w", encoding="utf-8") as file:
            json.dump(known, file, indent=1)
        os.replace(staged, path)  # whole or not at all
        return (replace(imported, scene_name=context.scene.name, known_heights=path), block.name, set(known)), ""

    def execute(self, context):
        return start_job(self, HEIGHTS_LABEL, lambda: self.request(context), run_again, finish_again,
                         lambda request: f"Reading {request[1]} again from {len(request[2])} selected buildings "
                                         f"in the background")


def run_again(request: tuple, job: jobs.Job):
    return run_block(request[0], job)


def finish_again(request: tuple, job: jobs.Job, kind: str, payload, report) -> bool:
    block_request, name, known = request
    if kind == "cancelled":
        announce(report, "WARNING", f"Heights From Selected on {name} cancelled; the scene is unchanged")
        return False
    if kind == "error":
        announce(report, "ERROR", f"Heights From Selected on {name} failed: {error_text(payload)}. The scene is "
                                  f"unchanged")
        return False
    manifest, clouds, solids = payload
    scene, block = bpy.data.scenes.get(block_request.scene_name), bpy.data.collections.get(name)
    try:
        if scene is None or block is None:
            raise ValueError(f"the block '{name}' or its scene is gone")
        changed = block_scene.refresh_buildings(scene, block, manifest, clouds, solids, known,
                                                block_request.at_altitude)
    except Exception as error:  # noqa: BLE001 - the builder already removed what it made
        traceback.print_exc()
        announce(report, "ERROR", f"Heights From Selected on {name} failed: {error_text(error)}. The scene is "
                                  f"unchanged")
        return False
    block[REQUEST_KEY] = json.dumps(asdict(block_request))
    unchanged = f"; {len(changed['unchanged'])} not read again" if changed["unchanged"] else ""
    announce(report, "INFO", f"Read {len(changed['updated'])} buildings of {name} again from {len(known)} "
                             f"selected{unchanged}{heights_note(manifest, False)} in {job.elapsed:.0f} s")
    return True
