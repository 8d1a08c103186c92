"""Add-on preferences: get the engine's Python packages (torch, OpenCV, plyfile, SciPy).

Either press Install, which runs Blender's own Python ``-m pip install
--target <extension user folder>/site-packages ...`` on a background thread,
or point "Existing Python Packages" at a site-packages folder that has them.
"""
from __future__ import annotations

import os

import bpy
from bpy.props import EnumProperty, StringProperty

from . import bridge, deps, jobs
from .ui import clock, draw_wrapped


def _paths_changed(self, context) -> None:
    deps.apply_paths()
    jobs.redraw()


class AIM2PCPreferences(bpy.types.AddonPreferences):
    bl_idname = bridge.ADDON_ID

    python_path: StringProperty(
        name="Existing Python Packages", subtype="DIR_PATH", update=_paths_changed,
        description="The site-packages folder of a Python 3.11 environment that has torch, OpenCV, plyfile and SciPy "
                    "(added to Blender's module search path after its own packages)")
    torch_build: EnumProperty(name="torch Build", items=deps.TORCH_BUILDS, default="CPU")

    def draw(self, context) -> None:
        layout = self.layout
        draw_dependency_status(layout)
        box = layout.box()
        box.label(text="Install into the extension's own folder with Blender's Python:")
        target = deps.user_site_packages()
        if target:
            box.label(text=target, icon="FILE_FOLDER")
        box.prop(self, "torch_build")
        refusal = deps.install_refusal(bpy.app.online_access)
        if refusal:
            draw_wrapped(box, refusal, 60, "ERROR", alert=True)
        job = jobs.current()
        if job is not None and job.label == INSTALL_LABEL:
            box.progress(factor=job.fraction, type="BAR", text=jobs.summary(job)[:100])
            box.label(text=f"{clock(job.elapsed)} elapsed, {clock(job.remaining)} left", icon="TIME")
            row = box.row()
            row.enabled = not job.cancelling
            row.operator("aim2pc.cancel", text="Cancelling..." if job.cancelling else "Cancel", icon="CANCEL")
        else:
            draw_wrapped(box, install_estimate(self.torch_build), 60, "INFO")
            box.operator("aim2pc.install_dependencies", icon="IMPORT")
        log = deps.log_path()
        if log and (job is not None and job.label == INSTALL_LABEL or os.path.isfile(log)):
            box.label(text=f"pip's output: {log}", icon="TEXT")
        box = layout.box()
        box.label(text="Or use the packages of an existing Python 3.11 environment:")
        box.prop(self, "python_path")


def draw_dependency_status(layout) -> bool:
    """Say plainly what is missing; True when the engine's packages are all there."""
    text = deps.problem()
    if not text:
        layout.label(text="Engine packages found: torch, OpenCV, plyfile, SciPy (numpy from Blender)", icon="CHECKMARK")
        return True
    draw_wrapped(layout, text, 60, "ERROR", alert=True)
    return False


INSTALL_LABEL = "Installing packages"


def install_estimate(torch_build: str) -> str:
    """What Install Engine Packages will download, and for how long, before it starts."""
    absent = deps.missing_names()
    return deps.estimate_text(absent or list(deps.REQUIREMENTS), torch_build)


class AIM2PC_OT_install_dependencies(bpy.types.Operator):
    """Install the engine's missing packages (torch, OpenCV, SciPy...) with Blender's Python into the extension's user folder (the preferences state the download's size and time)"""

    bl_idname = "aim2pc.install_dependencies"
    bl_label = "Install Engine Packages"
    bl_options = {"REGISTER", "INTERNAL"}

    @classmethod
    def poll(cls, context):
        return not jobs.busy()

    def execute(self, context):
        refusal = deps.install_refusal(bpy.app.online_access)
        if refusal:
            jobs.set_status("ERROR", refusal)
            self.report({"ERROR"}, refusal)
            return {"CANCELLED"}
        target = deps.user_site_packages(create=True)
        if not target:
            self.report({"ERROR"}, "No extension user folder: install AIM2PC as an extension (Get Extensions > "
                                   "Install from Disk) or set Existing Python Packages instead")
            return {"CANCELLED"}
        prefs = deps.preferences()
        torch_build = prefs.torch_build if prefs is not None else "CPU"
        # Only what is missing: a release build bundles every package but torch. With nothing missing, all
        # of them again (a reinstall).
        absent = deps.missing_names()
        requirements = deps.platform_requirements(names=absent) if absent else None
        expected_mb = sum(deps.download_estimate(absent or list(deps.REQUIREMENTS), torch_build).values())
        log = deps.log_path()
        outcome = {}

        def work(job):
            return deps.install(job, target, lambda folder: deps.install_command(folder, torch_build, requirements),
                                expected_mb, log)

        def on_finish(job, kind, payload):
            outcome["kind"] = kind
            if kind == "done":
                deps.apply_paths()
                still = deps.missing()
                if still:
                    jobs.set_status("ERROR", f"pip finished but {', '.join(still)} still cannot be found in {target}")
                else:
                    note = " (Blender's numpy kept)" if payload else ""
                    jobs.set_status("INFO", f"Installed the engine's packages into {target} in "
                                            f"{clock(job.elapsed)}{note}")
            elif kind == "cancelled":
                jobs.set_status("WARNING", "Package installation cancelled: nothing was installed")
            else:
                jobs.set_status("ERROR", f"Package installation failed: {payload}")
            if not job.synchronous:
                from .operators import report_from_timer

                report_from_timer(jobs.status.level, jobs.status.text)

        estimate = install_estimate(torch_build)
        print(f"AIM2PC: installing the engine's packages. {estimate}. pip's output: {log}")
        job = jobs.start(INSTALL_LABEL, work, on_finish)
        if job.synchronous:
            level = jobs.status.level
            self.report({level}, jobs.status.text)
            return {"FINISHED"} if outcome.get("kind") == "done" else {"CANCELLED"}
        self.report({"INFO"}, f"Installing the engine's packages in the background. {estimate}")
        return {"FINISHED"}
