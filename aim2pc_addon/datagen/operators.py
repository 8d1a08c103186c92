"""The panel's Generate Dataset and Export Training Data: each runs ``python -m aim2pc_addon.datagen`` as a
subprocess (Blender stays responsive), reads its JSON progress lines on a job thread and can cancel it.

Export first saves a copy of the open file (``save_as_mainfile(copy=True)``: the open file, its path and
its undo history are untouched), so the subprocess renders exactly the scene the user sees.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
import threading

import bpy

from ..common import jobs
from ..common.operators import JobOperator
from ..common.paths import output_folder
from ..common.bridge import engine
from . import cli

GENERATE_LABEL = "Generating dataset"
EXPORT_LABEL = "Exporting training data"


def run_datagen(argv: list[str], job: jobs.Job) -> dict:
    """Run the generator with ``argv`` in its own process, feeding ``job``'s progress; returns its counts."""
    command = cli.worker_command([*argv, "--jsonl"])
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env=cli.worker_environment(), cwd=cli.REPOSITORY_ROOT)
    counts = {"done": 0, "failed": {}, "resumed": 0}

    def stop_on_cancel():  # the generator's own SIGTERM handler stops its workers
        while process.poll() is None:
            if job.cancel_event.wait(0.2):
                process.terminate()
                return

    threading.Thread(target=stop_on_cancel, daemon=True).start()
    try:
        for line in process.stdout:
            if not line.startswith("{"):
                continue
            record = json.loads(line)
            if record["status"] == "started":
                counts["resumed"] = record["resumed"]
                job.progress(0, record["todo"])
            elif record["status"] in ("done", "failed"):
                if record["status"] == "done":
                    counts["done"] += 1
                else:
                    counts["failed"][record["name"]] = record["reason"]
                job.detail(record["name"])
                job.progress(record["finished"], record["todo"])
    finally:
        process.wait()
        errors = process.stderr.read()
    if job.cancel_event.is_set():
        raise jobs.Cancelled()
    # Exit 1 with failures listed: some buildings failed, and each says why. Any other failure (a crash, a
    # package the generator cannot import) is the run's, and its last error line is the reason.
    if process.returncode != 0 and not (process.returncode == 1 and counts["failed"]):
        last = (errors.strip().splitlines() or [f"exit status {process.returncode}"])[-1]
        raise RuntimeError(last.removeprefix("error: "))
    return counts


def typed(value: float) -> str:
    """A panel's float as the user typed it: Blender keeps it as a float32 (0.05 reads back as
    0.05000000074505806), which would give the generator other settings than the command line's 0.05."""
    return repr(round(float(value), 6))


def generate_arguments(settings, folder: str, roofs: list[str]) -> list[str]:
    """The generator's command line for the panel's settings (``scene.aim2pc``), as a user would type it."""
    return ["--out", folder, "--count", str(settings.generate_count), "--seed", str(settings.generate_seed),
            "--workers", str(settings.generate_workers), "--roofs", ",".join(roofs),
            "--gsd", typed(settings.generate_gsd_min), typed(settings.generate_gsd_max),
            "--points", str(settings.generate_points), "--samples", str(settings.generate_samples)]


def describe(counts: dict, what: str, folder: str) -> tuple[str, str]:
    text = f"{what} {counts['done']} building(s) into {folder}"
    if counts["resumed"]:
        text += f" ({counts['resumed']} already there)"
    if counts["failed"]:
        first = next(iter(counts["failed"].items()))
        text += f"; {len(counts['failed'])} failed, first {first[0]}: {first[1]}"
    return ("WARNING" if counts["failed"] else "INFO"), text


class _DatagenOperator(JobOperator):

    def launch(self, label: str, argv: list[str], what: str, folder: str, cleanup=None):
        outcome = {}

        def work(job):
            return run_datagen(argv, job)

        def on_finish(job, kind, payload):
            if cleanup:
                cleanup()
            if kind == "done":
                level, text = describe(payload, what, folder)
            elif kind == "cancelled":
                level, text = "WARNING", f"{label} cancelled; finished buildings are kept and a re-run resumes"
            else:
                level, text = "ERROR", f"{label} failed: {payload}"
            jobs.set_status(level, text)
            outcome["level"] = level
            if jobs.synchronous():
                self.report({level}, text)
            else:
                from ..common.operators import report_from_timer

                report_from_timer(level, text)

        jobs.start(label, work, on_finish)
        if jobs.synchronous():
            return {"FINISHED"} if outcome.get("level") != "ERROR" else {"CANCELLED"}
        self.report({"INFO"}, f"{label} in the background")
        return {"FINISHED"}


class AIM2PC_OT_generate_dataset(_DatagenOperator, bpy.types.Operator):
    """Generate procedural buildings (rendered views, masks, sampled points) as training data, in a separate \
Blender process; a re-run into the same folder resumes"""

    bl_idname = "aim2pc.generate_dataset"
    bl_label = "Generate Dataset"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return context.scene is not None and not jobs.busy()

    def execute(self, context):
        settings = context.scene.aim2pc
        folder = output_folder(settings.generate_folder, "aim2pc_synthetic")
        roofs = [roof for roof in engine("data.synthetic").ROOFS if roof in settings.generate_roofs]
        if not roofs:
            return self.fail("Choose at least one roof type")
        if settings.generate_gsd_min > settings.generate_gsd_max:
            return self.fail("The smallest metres per pixel is larger than the largest")
        return self.launch(GENERATE_LABEL, generate_arguments(settings, folder, roofs), "Generated", folder)


class AIM2PC_OT_export_dataset(_DatagenOperator, bpy.types.Operator):
    """Render the selected building meshes from straight above and write them as training data \
(RoofGraphDataset layout plus rendered masks, Blender-sampled points and meta), in a separate Blender process"""

    bl_idname = "aim2pc.export_dataset"
    bl_label = "Export Training Data"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return not jobs.busy() and any(o.type == "MESH" for o in context.selected_objects)

    def execute(self, context):
        settings = context.scene.aim2pc
        folder = output_folder(settings.export_folder, "aim2pc_dataset")
        names = [o.name for o in context.selected_objects if o.type == "MESH"]
        staging = tempfile.mkdtemp(prefix="aim2pc_export_")
        blend = os.path.join(staging, "scene.blend")
        try:
            bpy.ops.wm.save_as_mainfile(filepath=blend, copy=True, check_existing=False)
        except RuntimeError as error:
            shutil.rmtree(staging, ignore_errors=True)
            return self.fail(f"Could not save a copy of the scene for the export: {error}")
        argv = ["--from-blend", blend, "--scene", context.scene.name, "--out", folder,
                "--gsd", typed(settings.export_gsd), "--margin", str(settings.export_margin),
                "--samples", str(settings.export_samples), "--points", str(settings.export_points), "--objects", *names]
        return self.launch(EXPORT_LABEL, argv, "Exported", folder,
                           cleanup=lambda: shutil.rmtree(staging, ignore_errors=True))
