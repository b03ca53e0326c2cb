"""The client side of a batch: a Dask cluster, one future per job, a progress line over files, the summary.

By default a ``LocalCluster`` on this machine (loopback only): ``workers`` processes with one Dask thread each,
so that each process runs one capture at a time on its own onnxruntime sessions (``worker``); with
``scheduler`` the jobs go to an existing cluster instead (``dask scheduler`` and ``dask worker`` on each
machine, the same handmocap install, inputs and output folder at the same paths on every machine).

Each job is submitted with ``retries``: a task that raises an unexpected error runs again; a worker that dies
mid-task has its task rescheduled on another worker by the scheduler (up to its ``allowed-failures``). A job that
still fails gets an ``error`` report written here, so every input ends with a report.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import time
import uuid
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TextIO

from distributed import Client, LocalCluster, as_completed
from distributed.comm import get_address_host, get_address_host_port

from .jobs import BatchError, BatchJob, JobReport, JobResult
from .worker import run_job, usable_cores

log = logging.getLogger(__name__)

DEFAULT_RETRIES = 2
WORKER_WAIT_SECONDS = 60.0

OnResult = Callable[[JobResult, int, int], None]
"""``on_result(result, done, total)``: called on the client as each job finishes, in completion order."""


@dataclass(frozen=True)
class BatchSummary:
    """The outcome of a batch: every job's result in completion order, wall time, and the workers it started on."""

    results: tuple[JobResult, ...]
    seconds: float
    workers: int

    @property
    def converted(self) -> list[JobReport]:
        return [result.report for result in self.results if result.report.ok and not result.skipped]

    @property
    def skipped(self) -> list[JobReport]:
        return [result.report for result in self.results if result.skipped]

    @property
    def failed(self) -> list[JobReport]:
        return [result.report for result in self.results if not result.report.ok]

    @property
    def ok(self) -> bool:
        """Whether every file succeeded (converted now or by an earlier run)."""
        return not self.failed

    def text(self) -> str:
        """The summary the command line prints: counts, then one line per failed file."""
        files, workers = _count(len(self.results), "file"), _count(self.workers, "Dask worker")
        lines = [
            f"batch: {files} in {self.seconds:.1f} s on {workers}: "
            f"{len(self.converted)} converted, {len(self.skipped)} skipped, {len(self.failed)} failed"
        ]
        lines += [f"  failed: {report.error}" for report in self.failed]
        return "\n".join(lines)


def _count(number: int, noun: str) -> str:
    """``"1 file"``, ``"2 files"``."""
    return f"{number} {noun}{'' if number == 1 else 's'}"


def run_batch(
    jobs: Sequence[BatchJob],
    workers: int | None = None,
    scheduler: str | None = None,
    retries: int = DEFAULT_RETRIES,
    on_result: OnResult | None = None,
) -> BatchSummary:
    """Run every job on a Dask cluster and wait for all of them.

    Args:
        jobs: the jobs (``jobs.plan_jobs``).
        workers: worker processes of the local cluster (default: one per core); never more than there are jobs.
        scheduler: the address of an existing scheduler (``tcp://HOST:8786``) instead of a local cluster.
        retries: extra attempts of a task that raised an unexpected error.
        on_result: called with each result as it arrives.

    Raises:
        BatchError: the scheduler cannot be reached or has no workers.
    """
    start = time.perf_counter()
    results: list[JobResult] = []
    if not jobs:
        return BatchSummary((), 0.0, 0)
    with _client(min(workers or usable_cores(), len(jobs)), scheduler) as client:
        workers_info = client.scheduler_info(n_workers=-1)["workers"]
        slots = host_slots(workers_info)
        # Unique keys: two batches on one shared scheduler must not share a task for a same-named input.
        futures = {
            client.submit(
                run_job, job, slots, retries=retries, key=f"handmocap-{job.input.name}-{uuid.uuid4().hex}"
            ): job
            for job in jobs
        }
        for future in as_completed(futures):
            job = futures[future]
            try:
                result = future.result()
            except Exception as error:  # the task failed on every attempt, or its workers kept dying
                result = JobResult(_record_failure(job, f"{job.input}: {type(error).__name__}: {error}"))
            results.append(result)
            if on_result is not None:
                on_result(result, len(results), len(jobs))
        return BatchSummary(tuple(results), time.perf_counter() - start, len(workers_info))


def check_scheduler_address(address: str) -> None:
    """Raise ``BatchError`` unless ``address`` reads as a scheduler's address with a host and a port
    (``tcp://HOST:8786``), without connecting; called before anything is created."""
    try:
        get_address_host_port(address)
    except ValueError as error:
        raise BatchError(
            f"--scheduler {address}: not a Dask scheduler address like tcp://HOST:8786 ({error})"
        ) from None


def host_slots(workers: Mapping[str, Mapping[str, Any]]) -> dict[str, int]:
    """Tasks that run at once per host: the Dask threads of that host's workers (``workers``: the scheduler's
    worker info by address, ``Client.scheduler_info()["workers"]``)."""
    slots: Counter[str] = Counter()
    for address, info in workers.items():
        slots[get_address_host(address)] += int(info["nthreads"])
    return dict(slots)


@contextlib.contextmanager
def _client(workers: int, scheduler: str | None) -> Iterator[Client]:
    """A client of ``scheduler`` (which must have a worker within ``WORKER_WAIT_SECONDS``), else of a new
    loopback ``LocalCluster`` of ``workers`` single-threaded processes, closed afterwards."""
    if scheduler is None:
        log.info("starting a local Dask cluster of %d worker processes", workers)
        with (
            LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                # The scheduler serves its HTTP routes even without a dashboard, by default on 8787: any free port
                # instead, so that a second cluster on this machine starts without a warning about it.
                scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
            ) as cluster,
            Client(cluster) as client,
        ):
            yield client
        return
    try:
        client = Client(scheduler, timeout="20s")
    except (OSError, TimeoutError, ValueError) as error:
        raise BatchError(f"cannot reach the Dask scheduler at {scheduler} ({error})") from None
    with client:
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_SECONDS)
        except TimeoutError:
            raise BatchError(
                f"the Dask scheduler at {scheduler} has no workers (start some with dask worker)"
            ) from None
        yield client


def _record_failure(job: BatchJob, error: str) -> JobReport:
    """An ``error`` report for a job whose task never returned, written here (the worker could not)."""
    failure = JobReport.failure(job, error)
    try:
        failure.save(job.report_path)
    except OSError as problem:
        log.warning("%s: could not write %s (%s)", job.input, job.report_path, problem)
    return failure


class ProgressLine:
    """Progress over files on ``stream``: a rewritten ``[####....] done/total`` line on a terminal, with failed
    files and files with frames where no hand was found above it; elsewhere (a log) one line per finished file."""

    def __init__(self, stream: TextIO = sys.stderr) -> None:
        self.stream = stream
        self.terminal = stream.isatty()
        self.counts: Counter[str] = Counter()

    def __call__(self, result: JobResult, done: int, total: int) -> None:
        report = result.report
        state = "skipped" if result.skipped else "converted" if report.ok else "failed"
        self.counts[state] += 1
        lost = report.ok and not result.skipped and report.lost_track_frames > 0
        if result.skipped:
            detail = "unchanged since its report"
        elif report.ok:
            detail = f"{report.frames} frames, {report.seconds:.1f} s"
            detail += f"; no hand found in {report.lost_track_frames}" if lost else ""
        else:
            detail = report.error
        line = f"[{done}/{total}] {report.input}: {state} ({detail})"
        if not self.terminal:
            self.stream.write(line + "\n")
        else:
            if not report.ok or lost:
                self.stream.write(f"\r\033[K{line}\n")
            filled = round(30 * done / total)
            tally = ", ".join(f"{self.counts[name]} {name}" for name in ("converted", "skipped", "failed"))
            self.stream.write(f"\r\033[K[{'#' * filled}{'.' * (30 - filled)}] {done}/{total} files  {tally}")
            if done == total:
                self.stream.write("\n")
        self.stream.flush()
