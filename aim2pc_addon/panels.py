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
        if not settings.mask.strip():
            inputs.label(text="No mask: the engine needs one for now", icon="INFO")
        row = inputs.row(align=True)
        row.prop(settings, "use_gsd")
        sub = row.row(align=True)
        sub.enabled = settings.use_gsd
        sub.prop(settings, "gsd", text="m/px")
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


class AIM2PC_PT_training_data(bpy.types.Panel):
    bl_idname = "AIM2PC_PT_training_data"
    bl_label = "Training Data"
    bl_parent_id = "AIM2PC_PT_reconstruct"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "AIM2PC"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        settings = context.scene.aim2pc
        layout.label(text="Selected building meshes, rendered from above:")
        layout.prop(settings, "export_folder")
        layout.prop(settings, "export_gsd")
        layout.prop(settings, "export_margin")
        layout.prop(settings, "export_samples")
        layout.operator("aim2pc.export_dataset", icon="RENDER_STILL")
        layout.label(text="Then: python -m engine prepare --source <folder>")


CLASSES = (AIM2PC_PT_reconstruct, AIM2PC_PT_training_data)
