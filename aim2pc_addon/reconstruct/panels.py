"""The 3D Viewport sidebar panel (tab "AIM2PC"): Reconstruct, with the steps the checkpoint can take."""
from __future__ import annotations

import bpy

from ..common import bridge, jobs
from ..common.georef import image_georeference
from ..common.preferences import INSTALL_LABEL, draw_dependency_status
from ..common.surface import draw_surface_model
from ..common.ui import STATUS_ICONS, SidebarPanel, clock, draw_props, draw_wrapped
from .operators import RECONSTRUCT_LABEL
from .properties import chosen_checkpoint, chosen_steps
from .steps import checkpoint_steps, steps_problem


def draw_steps(layout, settings, ready: bool) -> None:
    """Sampler Steps: a menu of the steps the checkpoint can take where they are few, else a number field
    that says its range; an unsupported value (set before another checkpoint was chosen) as the number, in
    red, with why."""
    available = checkpoint_steps(chosen_checkpoint(settings)) if ready else None
    problem = steps_problem(chosen_steps(settings), available)
    if available is not None and available.menu and not problem:
        layout.prop(settings, "step_choice")
    else:
        row = layout.row()
        row.alert = bool(problem)
        row.prop(settings, "steps")
    if problem:
        draw_wrapped(layout, problem, 42, "ERROR", alert=True)
    elif available is not None and not available.menu:
        layout.label(text=f"This checkpoint takes {available.describe()} steps (-1: its own)", icon="INFO")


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
        located = image_georeference(bpy.path.abspath(settings.image.strip())) if settings.image.strip() else None
        row = inputs.row(align=True)
        row.prop(settings, "use_gsd")
        if located is not None:
            row.label(text=f"{located.gsd:.4g} m/px from the image", icon="WORLD")
        else:
            sub = row.row(align=True)
            sub.enabled = settings.use_gsd
            sub.prop(settings, "gsd", text="m/px")
        if settings.use_gsd:
            draw_props(inputs.column(align=True), settings, "eave_height", "ridge_height", "storeys",
                       "sun_elevation", "sun_azimuth", "sun_date", "sun_time", "height_correction")
            draw_surface_model(inputs, settings)
        inputs.prop(settings, "points")
        draw_steps(inputs, settings, ready)
        draw_props(inputs, settings, "seed", "device", "make_mesh")
        if settings.make_mesh:
            inputs.prop(settings, "mesh_method", text="Method")
        draw_props(inputs, settings, "checkpoint", "setup_camera")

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
            draw_wrapped(layout, jobs.status.text, 42, STATUS_ICONS.get(jobs.status.level, "INFO"),
                         alert=jobs.status.level == "ERROR")
