"""What every job-starting operator shares: start a job (in place under --background, else on the worker
thread), finish it on the main thread as one undo step, report from the timer, and Cancel."""
from __future__ import annotations

import contextlib

import bpy
from bpy.props import EnumProperty, StringProperty

from . import deps, jobs


def announce(report, level: str, text: str) -> None:
    """Say it in the panel's status line and in the Info log."""
    jobs.set_status(level, text)
    report({level}, text)


_pending: list = []  # (finisher, request, job, kind, payload) for AIM2PC_OT_finish_job


def window_context():
    wm = bpy.context.window_manager
    if wm is not None and wm.windows:
        window = wm.windows[0]
        return bpy.context.temp_override(window=window, screen=window.screen)
    return contextlib.nullcontext()


def finish_async(request, job: jobs.Job, kind: str, payload, finisher) -> None:
    """on_finish of a threaded job (timer, main thread): one internal operator call, one undo step.

    ``finisher(request, job, kind, payload, report)`` builds the result."""
    _pending.append((finisher, request, job, kind, payload))
    try:
        with window_context():
            bpy.ops.aim2pc.finish_job("EXEC_DEFAULT", True)
    except RuntimeError:
        pass  # an ERROR report raises here; it is already in the Info log and the panel
    finally:
        if _pending:  # the operator did not run (no context): finish without undo/report
            finisher, *item = _pending.pop()
            finisher(*item, report=lambda level, text: print("AIM2PC:", text))


def start_job(operator, label: str, make_request, run, finisher, started):
    """An operator's execute: ``make_request()`` -> (request, problem) on the main thread, then
    ``run(request, job)`` in place under --background (the operator's own undo step), else on the worker
    thread with ``finisher`` called from the timer as its own undo step. Returns the operator's result."""
    if jobs.busy():
        return operator.fail("Another AIM2PC job is running: wait for it or cancel it")
    request, problem = make_request()
    if request is None:
        return operator.fail(problem)
    if deps.missing():
        return operator.fail(deps.problem())
    jobs.set_status("INFO", "")

    def work(job):
        return run(request, job)

    if jobs.synchronous():
        outcome = {}

        def on_finish(job, kind, payload):
            outcome["built"] = finisher(request, job, kind, payload, operator.report)

        jobs.start(label, work, on_finish, sync=True)
        return {"FINISHED"} if outcome.get("built") else {"CANCELLED"}
    jobs.start(label, work, lambda job, kind, payload: finish_async(request, job, kind, payload, finisher))
    operator.report({"INFO"}, started(request))
    # Nothing has changed yet: the result is built, as its own undo step, when it arrives.
    return {"CANCELLED"}


class JobOperator:
    """What the operators that start a job share: they wait for no other job, and fail in the panel and log."""

    @classmethod
    def poll(cls, context):
        return context.scene is not None and not jobs.busy()

    def fail(self, text: str):
        jobs.set_status("ERROR", text)
        self.report({"ERROR"}, text)
        return {"CANCELLED"}


class AIM2PC_OT_finish_job(bpy.types.Operator):
    """Build a finished job's result (a reconstruction, a city block) into the scene (called by the add-on when the job ends)"""

    bl_idname = "aim2pc.finish_job"
    bl_label = "AIM2PC Result"
    bl_options = {"REGISTER", "UNDO", "INTERNAL"}

    def execute(self, context):
        if not _pending:
            return {"CANCELLED"}
        finisher, request, job, kind, payload = _pending.pop()
        return {"FINISHED"} if finisher(request, job, kind, payload, self.report) else {"CANCELLED"}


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
