"""Reconstruct and Cancel, and the internal operators that finish a job on the main thread."""
from __future__ import annotations

import contextlib
import os
import traceback
from dataclasses import dataclass

import bpy
from bpy.props import EnumProperty, StringProperty

from . import bridge, dataset, deps, jobs, scene as scene_builder

RECONSTRUCT_LABEL = "Reconstructing"


@dataclass(frozen=True)
class Request:
    """What the worker needs, read from the panel on the main thread (the worker never touches bpy)."""

    scene_name: str
    image: str
    mask: str | None
    checkpoint: str | None
    points: int
    steps: int | None
    seed: int
    device: str
    gsd: float | None
    make_mesh: bool
    mesh_method: str = "SOLID"

    @classmethod
    def from_scene(cls, scene) -> "tuple[Request | None, str]":
        settings = scene.aim2pc
        image = bpy.path.abspath(settings.image.strip()) if settings.image.strip() else ""
        mask = bpy.path.abspath(settings.mask.strip()) if settings.mask.strip() else None
        checkpoint = bpy.path.abspath(settings.checkpoint.strip()) if settings.checkpoint.strip() else None
        if not image:
            return None, "Choose an aerial image first"
        if not os.path.isfile(image):
            return None, f"Aerial image not found: {image}"
        if mask is not None and not os.path.isfile(mask):
            return None, f"Building mask not found: {mask}"
        if checkpoint is not None and not os.path.isfile(checkpoint):
            return None, f"Checkpoint not found: {checkpoint}"
        return cls(scene_name=scene.name, image=os.path.normpath(image),
                   mask=os.path.normpath(mask) if mask else None,
                   checkpoint=os.path.normpath(checkpoint) if checkpoint else None,
                   points=int(settings.points), steps=int(settings.steps) or None, seed=int(settings.seed),
                   device=settings.device, gsd=float(settings.gsd) if settings.use_gsd else None,
                   make_mesh=bool(settings.make_mesh), mesh_method=settings.mesh_method), ""


def run_engine(request: Request, job: jobs.Job):
    """The worker thread's part: import the engine (torch), reconstruct and, when asked, build the LoD2
    solid; no bpy here. Returns (reconstruction, solid or None)."""
    job.detail("Loading the engine")
    pipeline = deps.load_engine()
    try:
        result = pipeline.reconstruct(request.image, mask=request.mask, checkpoint=request.checkpoint,
                                      points=request.points, steps=request.steps, seed=request.seed,
                                      device=request.device, gsd=request.gsd, progress=job.progress,
                                      cancel=job.cancel_event)
    except pipeline.Cancelled:
        raise jobs.Cancelled() from None
    solid = None
    if request.make_mesh and request.mesh_method == "SOLID":
        job.detail("Building the LoD2 solid")
        solid = bridge.engine("geometry.mesh").solid_from_reconstruction(result)
    return result, solid


def error_text(error: BaseException) -> str:
    if type(error).__name__ == "EngineError" or isinstance(error, ImportError):
        return str(error)
    return f"{type(error).__name__}: {error} (details in the system console)"


def finish(request: Request, job: jobs.Job, kind: str, payload, report) -> bool:
    """Build the result, or say why not, on the main thread; True when something was added."""
    name = os.path.basename(request.image)
    if kind == "cancelled":
        where = f" at step {job.step} of {job.total}" if job.total else ""
        text = f"Reconstruction of {name} cancelled{where}; the scene is unchanged"
        jobs.set_status("WARNING", text)
        report({"WARNING"}, text)
        return False
    if kind == "error":
        text = f"Reconstruction of {name} failed: {error_text(payload)}. The scene is unchanged"
        jobs.set_status("ERROR", text)
        report({"ERROR"}, text)
        return False
    target = bpy.data.scenes.get(request.scene_name)
    if target is None:
        text = f"Scene '{request.scene_name}' is gone; the reconstruction of {name} was dropped"
        jobs.set_status("ERROR", text)
        report({"ERROR"}, text)
        return False
    payload, solid = payload
    try:
        objects = scene_builder.build(target, payload, request.image, make_mesh=request.make_mesh, solid=solid)
    except Exception as error:  # noqa: BLE001 - the builder already removed what it made
        traceback.print_exc()
        text = f"Building the scene for {name} failed: {error_text(error)}. The scene is unchanged"
        jobs.set_status("ERROR", text)
        report({"ERROR"}, text)
        return False
    collection = objects["collection"]
    text = (f"Reconstructed {len(payload.points)} points of {name} into collection '{collection.name}' "
            f"in {job.elapsed:.0f} s")
    level = "INFO"
    if solid is not None and solid.warnings:
        level, text = "WARNING", f"{text}; the solid: {'; '.join(solid.warnings)}"
    jobs.set_status(level, text)
    report({level}, text)
    return True


_pending: list = []  # (request, job, kind, payload) for AIM2PC_OT_finish_job


def window_context():
    wm = bpy.context.window_manager
    if wm is not None and wm.windows:
        window = wm.windows[0]
        return bpy.context.temp_override(window=window, screen=window.screen)
    return contextlib.nullcontext()


def finish_async(request: Request, job: jobs.Job, kind: str, payload) -> None:
    """on_finish of a threaded job (timer, main thread): one internal operator call, one undo step."""
    _pending.append((request, job, kind, payload))
    try:
        with window_context():
            bpy.ops.aim2pc.finish_job("EXEC_DEFAULT", True)
    except RuntimeError:
        pass  # an ERROR report raises here; it is already in the Info log and the panel
    finally:
        if _pending:  # the operator did not run (no context): finish without undo/report
            item = _pending.pop()
            finish(*item, report=lambda level, text: print("AIM2PC:", text))


class AIM2PC_OT_reconstruct(bpy.types.Operator):
    """Reconstruct the building's point cloud from the aerial image and mask (on a background thread)"""

    bl_idname = "aim2pc.reconstruct"
    bl_label = "Reconstruct"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return context.scene is not None and not jobs.busy()

    def fail(self, text: str):
        jobs.set_status("ERROR", text)
        self.report({"ERROR"}, text)
        return {"CANCELLED"}

    def execute(self, context):
        if jobs.busy():
            return self.fail("Another AIM2PC job is running: wait for it or cancel it")
        request, problem = Request.from_scene(context.scene)
        if request is None:
            return self.fail(problem)
        if deps.missing():
            return self.fail(deps.problem())
        jobs.set_status("INFO", "")

        def work(job):
            return run_engine(request, job)

        if jobs.synchronous():
            outcome = {}

            def on_finish(job, kind, payload):
                outcome["built"] = finish(request, job, kind, payload, self.report)

            jobs.start(RECONSTRUCT_LABEL, work, on_finish, sync=True)
            return {"FINISHED"} if outcome.get("built") else {"CANCELLED"}

        jobs.start(RECONSTRUCT_LABEL, work, lambda job, kind, payload: finish_async(request, job, kind, payload))
        self.report({"INFO"}, f"Reconstructing {os.path.basename(request.image)} in the background")
        # Nothing has changed yet: the result is built, as its own undo step, when it arrives.
        return {"CANCELLED"}


class AIM2PC_OT_finish_job(bpy.types.Operator):
    """Build a finished reconstruction into the scene (called by the add-on when the job ends)"""

    bl_idname = "aim2pc.finish_job"
    bl_label = "AIM2PC Reconstruction"
    bl_options = {"REGISTER", "UNDO", "INTERNAL"}

    def execute(self, context):
        if not _pending:
            return {"CANCELLED"}
        request, job, kind, payload = _pending.pop()
        return {"FINISHED"} if finish(request, job, kind, payload, self.report) else {"CANCELLED"}


class AIM2PC_OT_report(bpy.types.Operator):
    """Put a message from a background job in the Info log"""

    bl_idname = "aim2pc.report"
    bl_label = "AIM2PC Report"
    bl_options = {"INTERNAL"}

    level: EnumProperty(items=(("INFO", "Info", ""), ("WARNING", "Warning", ""), ("ERROR", "Error", "")),
                        options={"SKIP_SAVE"})
    message: StringProperty(options={"SKIP_SAVE"})

    def execute(self, context):
        self.report({self.level}, self.message)
        return {"CANCELLED"}


def report_from_timer(level: str, text: str) -> None:
    try:
        with window_context():
            bpy.ops.aim2pc.report(level=level, message=text)
    except RuntimeError:
        pass


class AIM2PC_OT_cancel(bpy.types.Operator):
    """Stop the running AIM2PC job at its next step; the scene stays as it was"""

    bl_idname = "aim2pc.cancel"
    bl_label = "Cancel"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return jobs.busy()

    def execute(self, context):
        if jobs.cancel():
            self.report({"INFO"}, "Cancelling at the next step")
        return {"FINISHED"}


class AIM2PC_OT_export_dataset(bpy.types.Operator):
    """Render the selected building meshes from straight above and write them as training data \
(RoofGraphDataset layout: image, roof label, mesh) for the engine's prepare command"""

    bl_idname = "aim2pc.export_dataset"
    bl_label = "Export Training Data"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return not jobs.busy() and any(o.type == "MESH" for o in context.selected_objects)

    def execute(self, context):
        settings = context.scene.aim2pc
        folder = bpy.path.abspath(settings.export_folder.strip() or "//aim2pc_dataset/")
        if not os.path.isabs(folder):
            return self._fail("Save the .blend file first, or give an absolute export folder")
        exported, skipped = [], []
        for obj in [o for o in context.selected_objects if o.type == "MESH"]:
            try:
                exported.append(dataset.export_building(context.scene, obj, folder, settings.export_gsd,
                                                        settings.export_margin, settings.export_samples))
            except Exception as error:  # noqa: BLE001 - one unusable building skips only itself
                skipped.append(f"{obj.name}: {error}")
        if not exported:
            return self._fail("Nothing exported: " + "; ".join(skipped))
        text = f"Exported {len(exported)} building(s) to {folder}"
        if skipped:
            text += f"; skipped {len(skipped)}: " + "; ".join(skipped)
        jobs.set_status("WARNING" if skipped else "INFO", text)
        self.report({"WARNING" if skipped else "INFO"}, text)
        return {"FINISHED"}

    def _fail(self, text):
        jobs.set_status("ERROR", text)
        self.report({"ERROR"}, text)
        return {"CANCELLED"}


CLASSES = (AIM2PC_OT_reconstruct, AIM2PC_OT_export_dataset, AIM2PC_OT_finish_job, AIM2PC_OT_report, AIM2PC_OT_cancel)
