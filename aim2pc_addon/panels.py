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


class SidebarPanel:
    """A panel in the 3D Viewport's sidebar tab "AIM2PC"."""

    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "AIM2PC"


class SubPanel(SidebarPanel):
    """A closed sub-panel of the AIM2PC panel."""

    bl_parent_id = "AIM2PC_PT_reconstruct"
    bl_options = {"DEFAULT_CLOSED"}


def draw_props(layout, settings, *names: str) -> None:
    """The settings ``names``, one under the other."""
    for name in names:
        layout.prop(settings, name)


def idle_column(layout):
    """A column that is greyed out while a job runs (its buttons would start another)."""
    column = layout.column()
    column.enabled = not jobs.busy()
    return column


class AIM2PC_PT_reconstruct(SidebarPanel, bpy.types.Panel):
    bl_idname = "AIM2PC_PT_reconstruct"
    bl_label = "AIM2PC"

    def draw(self, context):
        layout, settings = self.layout, context.scene.aim2pc
        job = jobs.current()
        ready = draw_dependency_status(layout) if job is None or job.label != RECONSTRUCT_LABEL else True
        if not ready:
            layout.operator("preferences.addon_show", text="Open AIM2PC Preferences",
                            icon="PREFERENCES").module = bridge.ADDON_ID

        inputs = layout.column()
        inputs.enabled = job is None
        draw_props(inputs, settings, "image", "mask", "mask_image", "mask_object")
        if not (settings.mask.strip() or settings.mask_image or settings.mask_object):
            inputs.label(text="No mask: the roof network finds the building", icon="INFO")
        row = inputs.row(align=True)
        row.prop(settings, "use_gsd")
        sub = row.row(align=True)
        sub.enabled = settings.use_gsd
        sub.prop(settings, "gsd", text="m/px")
        if settings.use_gsd:
            draw_props(inputs.column(align=True), settings, "eave_height", "ridge_height", "storeys")
        draw_props(inputs, settings, "points", "steps", "seed", "device", "make_mesh")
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


CLASSES = (AIM2PC_PT_reconstruct, AIM2PC_PT_training_data, AIM2PC_PT_generate_dataset)
