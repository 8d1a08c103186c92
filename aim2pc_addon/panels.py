"""The 3D Viewport sidebar panel (tab "AIM2PC")."""
from __future__ import annotations

import bpy

from . import bridge, jobs
from .preferences import INSTALL_LABEL, draw_dependency_status, wrap
from .operators import RECONSTRUCT_LABEL


def clock(seconds: float | None) -> str:
    if seconds is None:
        return "--:--"
    seconds = int(round(seconds))
    return f"{seconds // 60}:{seconds % 60:02d}"


STATUS_ICONS = {"INFO": "INFO", "WARNING": "ERROR", "ERROR": "CANCEL"}


class AIM2PC_PT_reconstruct(bpy.types.Panel):
    bl_idname = "AIM2PC_PT_reconstruct"
    bl_label = "AIM2PC"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "AIM2PC"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.aim2pc
        job = jobs.current()
        ready = draw_dependency_status(layout) if job is None or job.label != RECONSTRUCT_LABEL else True
        if not ready:
            layout.operator("preferences.addon_show", text="Open AIM2PC Preferences",
                            icon="PREFERENCES").module = bridge.ADDON_ID

        inputs = layout.column()
        inputs.enabled = job is None
        inputs.prop(settings, "image")
        inputs.prop(settings, "mask")
        inputs.prop(settings, "mask_image")
        inputs.prop(settings, "mask_object")
        if not (settings.mask.strip() or settings.mask_image or settings.mask_object):
            inputs.label(text="No mask: the roof network finds the building", icon="INFO")
        row = inputs.row(align=True)
        row.prop(settings, "use_gsd")
        sub = row.row(align=True)
        sub.enabled = settings.use_gsd
        sub.prop(settings, "gsd", text="m/px")
        if settings.use_gsd:
            heights = inputs.column(align=True)
            heights.prop(settings, "eave_height")
            heights.prop(settings, "ridge_height")
            heights.prop(settings, "storeys")
        inputs.prop(settings, "points")
        inputs.prop(settings, "steps")
        inputs.prop(settings, "seed")
        inputs.prop(settings, "device")
        inputs.prop(settings, "make_mesh")
        if settings.make_mesh:
            inputs.prop(settings, "mesh_method", text="Method")
        inputs.prop(settings, "checkpoint")

        if job is not None:
            box = layout.box()
            if job.total:
                text = (f"Step {job.step}/{job.total}   {clock(job.elapsed)} elapsed   "
                        f"{clock(job.remaining)} left")
            else:
                text = f"{job.text or job.label}   {clock(job.elapsed)} elapsed"
            box.label(text=job.label if job.label != INSTALL_LABEL else "Installing engine packages")
            box.progress(factor=job.fraction, type="BAR", text=text)
            row = box.row()
            row.enabled = not job.cancelling
            row.operator("aim2pc.cancel", text="Cancelling..." if job.cancelling else "Cancel", icon="CANCEL")
        else:
            row = layout.row()
            row.scale_y = 1.4
            row.enabled = ready and bool(settings.image.strip())
            row.operator("aim2pc.reconstruct", icon="OUTLINER_OB_POINTCLOUD")

        if jobs.status.text:
            col = layout.column(align=True)
            col.alert = jobs.status.level == "ERROR"
            for index, line in enumerate(wrap(jobs.status.text, 42)):
                col.label(text=line, icon=STATUS_ICONS.get(jobs.status.level, "INFO") if index == 0 else "BLANK1")


class _SubPanel:
    """A closed sub-panel of the AIM2PC panel."""

    bl_parent_id = "AIM2PC_PT_reconstruct"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "AIM2PC"
    bl_options = {"DEFAULT_CLOSED"}


class AIM2PC_PT_training_data(_SubPanel, bpy.types.Panel):
    bl_idname = "AIM2PC_PT_training_data"
    bl_label = "Training Data"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.aim2pc
        layout.label(text="Selected building meshes, rendered from above:")
        layout.prop(settings, "export_folder")
        layout.prop(settings, "export_gsd")
        layout.prop(settings, "export_margin")
        layout.prop(settings, "export_samples")
        layout.prop(settings, "export_points")
        layout.operator("aim2pc.export_dataset", icon="RENDER_STILL")
        layout.label(text="Then: python -m engine prepare --source <folder>")


class AIM2PC_PT_generate_dataset(_SubPanel, bpy.types.Panel):
    bl_idname = "AIM2PC_PT_generate_dataset"
    bl_label = "Generate Dataset"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.aim2pc
        column = layout.column()
        column.enabled = not jobs.busy()
        column.label(text="Procedural buildings, rendered headless:")
        column.prop(settings, "generate_folder")
        column.prop(settings, "generate_count")
        column.prop(settings, "generate_seed")
        column.prop(settings, "generate_workers")
        column.prop(settings, "generate_roofs")
        row = column.row(align=True)
        row.prop(settings, "generate_gsd_min")
        row.prop(settings, "generate_gsd_max")
        column.prop(settings, "generate_points")
        column.prop(settings, "generate_samples")
        column.operator("aim2pc.generate_dataset", icon="MOD_BUILD")
        layout.label(text="Progress and Cancel show above")


CLASSES = (AIM2PC_PT_reconstruct, AIM2PC_PT_training_data, AIM2PC_PT_generate_dataset)
