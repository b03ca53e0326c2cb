"""The task a Dask worker runs for one job, and the per-process cache of what is costly to create.

A worker process loads its onnxruntime sessions (``CaptureModels``) the first time a job needs them and keeps
them for every later job with the same model files, provider and thread count; for a Blender format it imports
``bpy`` (through ``addon.blender.output``) once as well. ``bpy`` holds one scene per process and is not
thread-safe, so Blender writes take the process's lock: a worker started with several threads captures in
parallel but writes one Blender file at a time.

Threads: a job whose ``settings.threads`` is 0 (the default) gives onnxruntime this machine's cores divided by
the tasks that run on it at once (the client counts the Dask threads of every worker per host, ``slots``), so
that workers × threads fits the cores; an explicit ``--threads`` is used as it is.

Expected failures (``HandMocapError``: a corrupt or unreadable input, a setting the input breaks) become an
``error`` report; anything else propagates, so that Dask retries the task (``retries=``), and a worker that dies
mid-task has its task rescheduled on another worker by the scheduler.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
from distributed import get_worker
from distributed.comm import get_address_host

from ..core.errors import HandMocapError
from ..core.take import Take
from ..inference.pipeline import CaptureModels, CaptureSettings, capture_take
from .jobs import BatchJob, JobReport, JobResult, source_hash

log = logging.getLogger(__name__)


class _ProcessCache:
    """What one worker process creates once: models per (files, provider, threads), and the Blender writer."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.blender_lock = threading.Lock()
        self._models: dict[tuple[object, ...], CaptureModels] = {}
        self._blender_writer: Callable[..., Path] | None = None

    def models(self, settings: CaptureSettings) -> CaptureModels:
        key = (settings.detnet_file(), settings.iknet, settings.hand_model, settings.detector, settings.palm_detection)
        key += (settings.provider, settings.threads)
        with self._lock:
            if key not in self._models:
                log.info(
                    "process %d: loading models (%s, %d threads)", os.getpid(), settings.provider, settings.threads
                )
                self._models[key] = CaptureModels.load(settings)
            return self._models[key]

    def blender_writer(self, output: Path) -> Callable[..., Path]:
        """``addon.blender.output.save_capture_output`` (importing ``bpy`` the first time)."""
        with self._lock:
            if self._blender_writer is None:
                try:
                    from ..blender.output import save_capture_output
                except ModuleNotFoundError as error:
                    if error.name != "bpy":
                        raise
                    raise HandMocapError(
                        f"{output}: writing {output.suffix} needs Blender's bpy module on this worker "
                        "(bash scripts/setup.sh blender)"
                    ) from None
                self._blender_writer = save_capture_output
            return self._blender_writer


_CACHE = _ProcessCache()


def run_job(job: BatchJob, slots: Mapping[str, int]) -> JobResult:
    """Capture one input and write its output and report, or skip it when its report still matches.

    Args:
        job: the input, its settings and output.
        slots: tasks that run at once per host (``"127.0.0.1": 2``), for the automatic thread count.

    Returns:
        The job's report (``skipped`` when an earlier run's report matched and nothing was written).
    """
    start = time.perf_counter()
    worker = _worker_address()
    try:
        source = source_hash(job.input)
    except OSError as error:
        failure = JobReport.failure(job, f"{job.input}: cannot read ({error.strerror or error})", worker=worker)
        failure.save(job.report_path)
        return JobResult(failure)
    previous = JobReport.load(job.report_path)
    if previous is not None and previous.matches(job, source):
        return JobResult(previous, skipped=True)

    warnings: list[str] = []

    def report(level: str, message: str) -> None:
        if level == "WARNING":
            warnings.append(message)
        log.debug("%s: %s: %s", job.input.name, level, message)

    try:
        take = _capture(job, _threads(job.settings.threads, worker, slots), report)
    except HandMocapError as error:
        seconds = time.perf_counter() - start
        outcome = JobReport.failure(job, str(error), source, warnings=tuple(warnings), seconds=seconds, worker=worker)
    else:
        outcome = JobReport(
            input=str(job.input),
            output=str(job.output),
            status="ok",
            source_hash=source,
            settings_hash=job.settings_hash,
            settings=job.fingerprint,
            frames=take.num_frames,
            fps=take.fps,
            hand=",".join(take.sides),
            mean_confidence=_mean_confidence(take),
            lost_track_frames=_lost_frames(take, job.settings),
            absent_frames={hand.hand: int(np.sum(~hand.presence)) for hand in take},
            warnings=tuple(warnings),
            seconds=time.perf_counter() - start,
            worker=worker,
        )
    outcome.save(job.report_path)
    log.info("%s: %s in %.1f s", job.input.name, outcome.status, outcome.seconds)
    return JobResult(outcome)


def _mean_confidence(take: Take) -> float:
    """DetNet's joint confidence averaged over every frame and joint of one hand, or of two over their frames in
    view."""
    if len(take) == 1:
        return float(np.mean(take.hands[0].confidence))
    return float(np.mean(np.concatenate([hand.confidence[hand.presence] for hand in take])))


def _lost_frames(take: Take, settings: CaptureSettings) -> int:
    """Frames where the tracker found no hand: one hand's below its ``min_confidence``, or two hands' where
    neither is in view."""
    if len(take) == 1:
        return int(np.sum(~settings.tracker.found_hand(take.hands[0].confidence)))
    return int(np.sum(~np.any([hand.presence for hand in take], axis=0)))


def _capture(job: BatchJob, threads: int, report: Callable[[str, str], None]) -> Take:
    """Run the capture on this process's models; ``capture_take`` writes ``.npz`` itself, Blender formats here."""
    settings = dataclasses.replace(job.settings, threads=threads)
    models = _CACHE.models(settings)
    result = capture_take(settings, report=report, models=models)
    if job.output.suffix != ".npz":
        write = _CACHE.blender_writer(job.output)
        with _CACHE.blender_lock:
            write(result, job.output, models.hand_model, root_motion=job.root_motion, focal=settings.focal)
    return result


def _threads(requested: int, worker: str, slots: Mapping[str, int]) -> int:
    """onnxruntime threads of one task: ``requested``, or (0) this machine's cores over its concurrent tasks
    (one thread when this worker's host is not in ``slots``, e.g. a worker that joined after the batch began)."""
    if requested > 0:
        return requested
    concurrent = slots.get(get_address_host(worker)) if worker else None
    return max(1, usable_cores() // concurrent) if concurrent else 1


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity where the system tells it)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _worker_address() -> str:
    try:
        return get_worker().address
    except ValueError:  # not on a Dask worker (a direct call)
        return ""
