"""Where a batch's jobs run: inline, in a pool of worker processes, or one share under ``torchrun``.

Each worker builds its models once (the pipeline and the height correction) and maps the orthophoto from one
file the main process wrote (``numpy.memmap``): the workers share its pages instead of each holding a copy, and
the crops they cut are views of it. The pool starts before the block is planned, so that the workers load
their models while the main process reads the block's cues. Ctrl-C reaches the whole process group: the
parent alone handles it (one line), stopping the pool; a worker ends with its parent.
"""
from __future__ import annotations

import os
import signal
import sys
import tempfile
import threading
from contextlib import contextmanager
from dataclasses import dataclass, replace

import numpy as np

from ..errors import EngineError
from ..settings import torchrun_environment
from .buildings import run_job


@dataclass
class Worker:
    """What one process reconstructs with: the pipeline, the learned height correction (None: not asked for)
    and the orthophoto."""

    pipeline: object
    correction: object
    photo: object  # engine.geo.orthophoto.Orthophoto, its rgb a view of the shared file in a worker process


def build_worker(settings, device, photo, pipeline=None) -> Worker:
    """A Worker for this process: ``pipeline`` where the caller holds one, else loaded whole from
    ``settings.pipeline`` (None: the shipped folder), with ``settings.checkpoint`` as its refinement if given."""
    from ..pipeline import ReconstructionPipeline

    if pipeline is None:
        pipeline = ReconstructionPipeline.from_pretrained(settings.pipeline, device, checkpoint=settings.checkpoint)
    correction = None
    if settings.height_correction == "learned" and settings.heights != "default":
        correction = pipeline.height_correction
        if correction is None:
            raise EngineError("the learned height correction needs the pipeline's height correction: load the "
                              "pipeline with ReconstructionPipeline.from_pretrained, or use --height-correction none")
    return Worker(pipeline, correction, photo)


_worker: Worker | None = None  # a worker process's own, built by its pool initializer
_worker_error: Exception | None = None  # why it could not be built: its jobs raise it


def start_worker(settings, device, threads, parent: int, photo_file: str, photo) -> None:
    """Pool initializer: this worker process's signals, torch threads, models and view of the orthophoto
    (``photo`` without its pixels, which are in ``photo_file``)."""
    global _worker, _worker_error
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before prctl
        os._exit(1)
    import torch

    if threads:
        torch.set_num_threads(threads)
    pixels = np.memmap(photo_file, dtype=np.uint8, mode="r", shape=photo.rgb)
    try:
        _worker = build_worker(settings, device, replace(photo, rgb=pixels))
    except Exception as error:  # noqa: BLE001 - an initializer that raises is restarted by the pool forever
        _worker_error = error


def run_worker_job(job) -> list[dict]:
    """One job in a worker process; a worker that could not be built raises why, which ends the run."""
    if _worker_error is not None:
        raise _worker_error
    return run_job(_worker, job)


class Runner:
    """Runs jobs inline (``workers`` 1) or in a pool of ``workers`` processes. Every process that reconstructs,
    this one too while the runner is open, does so with one torch thread, so that a block's result does not
    depend on the worker count or the machine's cores: above one thread torch sends 1x1 convolutions of small
    batches to oneDNN (ATen's ``use_mkldnn``), whose sums give other last digits, and the refinement can grow
    them to centimetres. Use as a context manager; :meth:`results` yields each job's records as it ends."""

    def __init__(self, photo, settings, device: str, workers: int, pipeline=None):
        self.photo, self.settings, self.device, self.workers = photo, settings, device, workers
        self.pipeline, self.pool, self.photo_file, self.inline, self.threads = pipeline, None, None, None, None

    def __enter__(self):
        if self.workers <= 1:  # this process reconstructs; a pool's parent needs no torch
            import torch

            self.threads = torch.get_num_threads()
            torch.set_num_threads(1)
        if self.workers > 1:
            import multiprocessing

            handle, self.photo_file = tempfile.mkstemp(prefix="aim2pc-orthophoto-", suffix=".rgb")
            with os.fdopen(handle, "wb") as file:
                file.write(np.ascontiguousarray(self.photo.rgb).tobytes())
            bare = replace(self.photo, rgb=self.photo.rgb.shape)  # the pixels travel as the file
            with sigint_ignored():
                self.pool = multiprocessing.get_context("spawn").Pool(
                    self.workers, initializer=start_worker,
                    initargs=(self.settings, self.device, 1, os.getpid(), self.photo_file, bare))
        return self

    def results(self, jobs):
        if self.pool is not None:
            yield from self.pool.imap_unordered(run_worker_job, jobs)
            return
        if jobs and self.inline is None:
            self.inline = build_worker(self.settings, self.device, self.photo, self.pipeline)
        for job in jobs:
            yield run_job(self.inline, job)

    def __exit__(self, *exc):
        if self.pool is not None:
            self.pool.terminate()
            self.pool.join()
        if self.photo_file is not None:
            os.unlink(self.photo_file)
        if self.threads is not None:
            import torch

            torch.set_num_threads(self.threads)
        return False


@contextmanager
def sigint_ignored():
    """Ctrl-C ignored while the pool starts its workers, which inherit that until start_worker ignores it
    for good (a worker hit while importing would print a traceback); signals can only be set on the main
    thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def distributed() -> tuple[int, int]:
    """(rank, world size) under torchrun (RANK, WORLD_SIZE in the environment), else (0, 1); an environment
    torchrun would not set is refused in one line (engine.settings.torchrun_environment)."""
    return torchrun_environment()
