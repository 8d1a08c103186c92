"""Add-on preferences: get the engine's Python packages (torch, OpenCV, plyfile, SciPy).

Either press Install, which runs Blender's own Python ``-m pip install
--target <extension user folder>/site-packages ...`` on a background thread,
or point "Existing Python Packages" at a site-packages folder that has them.
"""
from __future__ import annotations

import bpy
from bpy.props import EnumProperty, StringProperty

from . import bridge, deps, jobs
from .ui import draw_wrapped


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
            box.progress(factor=0.0, type="BAR", text=f"Installing ({job.elapsed:.0f} s): {job.text}"[:100])
            box.operator("aim2pc.cancel", icon="CANCEL")
        else:
            box.operator("aim2pc.install_dependencies", icon="IMPORT")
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


class AIM2PC_OT_install_dependencies(bpy.types.Operator):
    """Install torch, OpenCV, plyfile and SciPy with Blender's Python into the extension's user folder (downloads ~200 MB+)"""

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
        # Only what is missing: a release build bundles every package but torch. With nothing missing, all
        # of them again (a reinstall).
        absent = deps.missing_names()
        command = deps.install_command(target, prefs.torch_build if prefs is not None else "CPU",
                                       deps.platform_requirements(names=absent) if absent else None)
        outcome = {}

        def work(job):
            deps.run_pip(job, command)

        def on_finish(job, kind, payload):
            outcome["kind"] = kind
            if kind == "done":
                removed = deps.remove_shadowing(target)
                deps.apply_paths()
                still = deps.missing()
                if still:
                    jobs.set_status("ERROR", f"pip finished but {', '.join(still)} still cannot be found in {target}")
                else:
                    note = " (Blender's numpy kept)" if removed else ""
                    jobs.set_status("INFO", f"Installed the engine's packages into {target}{note}")
            elif kind == "cancelled":
                jobs.set_status("WARNING", "Package installation cancelled")
            else:
                jobs.set_status("ERROR", f"Package installation failed: {payload}")
            if not job.synchronous:
                from .operators import report_from_timer

                report_from_timer(jobs.status.level, jobs.status.text)

        print("AIM2PC: running", " ".join(command))
        job = jobs.start(INSTALL_LABEL, work, on_finish)
        if job.synchronous:
            level = jobs.status.level
            self.report({level}, jobs.status.text)
            return {"FINISHED"} if outcome.get("kind") == "done" else {"CANCELLED"}
        self.report({"INFO"}, "Installing the engine's packages in the background (see the system console)")
        return {"FINISHED"}
