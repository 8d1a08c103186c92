"""One job at a time: work on a background thread, results on Blender's main thread.

A job's ``work(job)`` runs on a worker thread and may only compute: it
reports through ``job.progress(step, total)`` and ``job.detail(text)``, which
put messages on a thread-safe queue, and it should stop soon after
``job.cancel_event`` is set (raising :class:`Cancelled`). ``poll`` drains the
queue on the main thread (a ``bpy.app.timers`` callback), so everything that
touches bpy data (the ``on_finish`` callback, redraws, listeners) runs there.

Without an event loop (``blender --background``, the bpy module) the same job
runs synchronously: ``start`` calls ``work`` in place and returns after
``on_finish``. Tests set ``FORCE_ASYNC`` to use the thread and then call
``poll`` themselves, as the timer would. While a job runs on its thread, Blender's status bar shows it
(``draw_status_bar``): its progress, what it is doing and a Cancel button.
"""
from __future__ import annotations

import queue
import threading
import time
import traceback
from dataclasses import dataclass

import bpy

from .errors import is_engine_error

POLL_INTERVAL = 0.1  # seconds between timer polls while a job runs
FORCE_ASYNC = False  # tests: run on the thread even without an event loop, and drive poll() by hand


class Cancelled(Exception):
    """Raised by a job's work when it stops because its cancel event was set."""


class Busy(Exception):
    """Another job is still running."""


@dataclass
class Status:
    """The last thing the add-on has to say in its panel (and said in the Info log)."""

    level: str = "INFO"  # INFO, WARNING or ERROR
    text: str = ""


class Job:
    def __init__(self, label: str, work, on_finish):
        self.label = label
        self.work = work
        self.on_finish = on_finish  # on_finish(job, kind, payload): kind is "done", "cancelled" or "error"
        self.cancel_event = threading.Event()
        self.queue: queue.Queue = queue.Queue()
        self.thread: threading.Thread | None = None
        self.synchronous = False
        self.started = time.monotonic()
        self.step = 0
        self.total = 0
        self.text = ""

    # Called from the worker thread (or inline when synchronous).
    def progress(self, step: int, total: int) -> None:
        self.queue.put(("progress", (int(step), int(total))))
        if self.synchronous:
            _drain(self)

    def detail(self, text: str) -> None:
        self.queue.put(("detail", str(text)))
        if self.synchronous:
            _drain(self)

    # Read on the main thread.
    @property
    def elapsed(self) -> float:
        return time.monotonic() - self.started

    @property
    def remaining(self) -> float | None:
        if self.step <= 0 or self.total <= 0:
            return None
        return self.elapsed / self.step * max(self.total - self.step, 0)

    @property
    def fraction(self) -> float:
        return self.step / self.total if self.total > 0 else 0.0

    @property
    def cancelling(self) -> bool:
        return self.cancel_event.is_set()


_current: Job | None = None
status = Status()
# Callables listeners(job) run on the main thread after every progress message (the panel's redraw, tests).
listeners: list = []


def current() -> Job | None:
    return _current


def busy() -> bool:
    return _current is not None


def set_status(level: str, text: str) -> None:
    status.level, status.text = level, text
    redraw()


def synchronous() -> bool:
    """True where no event loop will run a timer: background mode, the bpy module, no window."""
    if FORCE_ASYNC:
        return False
    if bpy.app.background:
        return True
    wm = bpy.context.window_manager
    return wm is None or len(wm.windows) == 0


def start(label: str, work, on_finish, sync: bool | None = None) -> Job:
    """Run ``work(job)``; ``on_finish(job, kind, payload)`` follows on the main thread.

    Synchronous (``sync`` or no event loop): returns after ``on_finish``.
    """
    global _current
    if _current is not None:
        raise Busy(f"{_current.label} is still running: wait for it or cancel it")
    job = Job(label, work, on_finish)
    job.synchronous = synchronous() if sync is None else sync
    _current = job
    if job.synchronous:
        _run(job)
        _drain(job)
        return job
    job.thread = threading.Thread(target=_run, args=(job,), name=f"AIM2PC {label}", daemon=True)
    job.thread.start()
    if draw_status_bar not in bpy.types.STATUSBAR_HT_header._dyn_ui_initialize():
        bpy.types.STATUSBAR_HT_header.append(draw_status_bar)
    if not bpy.app.timers.is_registered(poll):
        bpy.app.timers.register(poll, first_interval=POLL_INTERVAL, persistent=True)
    return job


def cancel() -> bool:
    """Ask the running job to stop at its next step; False when nothing runs."""
    if _current is None:
        return False
    _current.cancel_event.set()
    redraw()
    return True


def _run(job: Job) -> None:
    try:
        result = job.work(job)
    except Cancelled:
        job.queue.put(("cancelled", None))
    except BaseException as error:  # noqa: BLE001 - every failure must reach the main thread
        if job.cancel_event.is_set() and type(error).__name__ == "Cancelled":
            job.queue.put(("cancelled", None))
        else:
            if not is_engine_error(error):
                traceback.print_exc()
            job.queue.put(("error", error))
    else:
        if job.cancel_event.is_set():
            # Cancelled after the last step: the result is dropped, as promised.
            job.queue.put(("cancelled", None))
        else:
            job.queue.put(("done", result))


def _drain(job: Job) -> bool:
    """Handle the job's queued messages on the main thread; True once it has finished."""
    global _current
    while True:
        try:
            kind, payload = job.queue.get_nowait()
        except queue.Empty:
            return False
        if kind == "progress":
            job.step, job.total = payload
            for listener in list(listeners):
                try:
                    listener(job)
                except Exception:  # noqa: BLE001 - a broken listener must not stop the job
                    traceback.print_exc()
            redraw()
            continue
        if kind == "detail":
            job.text = payload
            redraw()
            continue
        if _current is job:
            _current = None
        bpy.types.STATUSBAR_HT_header.remove(draw_status_bar)
        try:
            job.on_finish(job, kind, payload)
        except Exception:  # noqa: BLE001
            traceback.print_exc()
            set_status("ERROR", f"{job.label} failed while finishing: see the system console")
        redraw()
        return True


def poll():
    """The timer callback: handle what the worker said; None unregisters the timer when no job is left."""
    job = _current
    if job is None:
        return None
    _drain(job)
    if _current is not None and time.monotonic() - _last_redraw > 1.0:
        redraw()  # keep the elapsed and remaining time ticking between steps
    return POLL_INTERVAL if _current is not None else None


_last_redraw = 0.0


def summary(job: Job) -> str:
    """The job in one line: how far it is (when it counts) and what it is doing."""
    parts = [f"{job.fraction * 100:.0f}%" if job.total else "", job.text or job.label]
    return " ".join(part for part in parts if part)


def draw_status_bar(self, context) -> None:
    """Blender's status bar while a job runs on its thread: its label, progress and a Cancel button."""
    job = _current
    if job is None:
        return
    row = self.layout.row(align=True)
    row.progress(factor=job.fraction, type="BAR", text=f"AIM2PC {job.label}: {summary(job)}"[:90])
    row.operator("aim2pc.cancel", text="", icon="CANCEL")


def redraw() -> None:
    """Redraw the areas that show the job (3D Viewport sidebar, preferences)."""
    global _last_redraw
    _last_redraw = time.monotonic()
    wm = getattr(bpy.context, "window_manager", None)
    if wm is None:
        return
    for window in wm.windows:
        screen = window.screen
        if screen is None:
            continue
        for area in screen.areas:
            if area.type in {"VIEW_3D", "PREFERENCES", "STATUSBAR"}:
                area.tag_redraw()


def shutdown(timeout: float = 5.0) -> None:
    """Stop everything (unregister, file load): cancel the job, drop its result, remove the timer."""
    global _current
    job, _current = _current, None
    if job is not None:
        job.cancel_event.set()
        if job.thread is not None and job.thread.is_alive():
            job.thread.join(timeout)
    if bpy.app.timers.is_registered(poll):
        bpy.app.timers.unregister(poll)
    bpy.types.STATUSBAR_HT_header.remove(draw_status_bar)
    listeners.clear()
