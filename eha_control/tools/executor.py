"""Independent jobs on a pool of workers: Dask distributed (a LocalCluster or a running scheduler) or a
local process pool, with the same outcome either way.

`run_all(fn, jobs, spec)` returns one `Outcome` per job, in the jobs' order. A job that raises, or whose
worker dies, is run once more (`RETRIES`); if it fails again its outcome says why (`Outcome.error`) and the
others go on: nothing is dropped and nothing waits forever on a lost worker. `fn` must be a module-level
function (workers import it) and its result must not depend on which worker runs it.
"""
from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import logging
import os
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from typing import Any

EXECUTORS = ("dask", "processes")
RETRIES = 1  # a job that raised or lost its worker runs this many more times before it is reported as failed
CONNECT_TIMEOUT_S = 10.0  # --scheduler: give up on an unreachable scheduler after this long [s]
LOOPBACK = "127.0.0.1"  # the LocalCluster's scheduler, workers and their HTTP servers listen here only (free ports)


class ExecutorError(RuntimeError):
    """The executor could not be started or reached (one line for the user)."""


@dataclasses.dataclass(frozen=True)
class ExecutorSpec:
    """Where jobs run: `kind` dask (LocalCluster of `workers`, or the cluster at `scheduler`) or processes."""

    kind: str = "dask"
    workers: int | None = None  # default: one per core
    scheduler: str | None = None  # tcp://HOST:PORT of a running Dask scheduler
    progress: bool | None = None  # a progress bar on stderr; None: only when stderr is a terminal

    def n_workers(self) -> int:
        return self.workers or os.cpu_count() or 1

    def describe(self) -> str:
        if self.kind == "processes":
            return f"process pool, {self.n_workers()} workers"
        return f"Dask scheduler {self.scheduler}" if self.scheduler else \
            f"Dask LocalCluster, {self.n_workers()} worker processes x 1 thread"


@dataclasses.dataclass(frozen=True)
class Outcome:
    """One job's result, or why it failed after its retries; `attempts` counts its runs."""

    value: Any = None
    error: str | None = None
    attempts: int = 1

    @property
    def ok(self) -> bool:
        return self.error is None


def _why(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _bar(total: int, enabled: bool | None, what: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, disable=False if enabled else None if enabled is None else True,
                unit=what, smoothing=0.1, dynamic_ncols=True)


Runner = Callable[[Callable[[Any], Any], Sequence[Any]], list[Outcome]]


def run_all(fn: Callable[[Any], Any], jobs: Sequence[Any], spec: ExecutorSpec, what: str = "job"
            ) -> list[Outcome]:
    """`fn` over `jobs` on the executor `spec` names; one Outcome per job, in order (ExecutorError if the
    executor cannot be had)."""
    if not jobs:
        return []
    with open_runner(spec, what) as run:
        return run(fn, jobs)


@contextlib.contextmanager
def open_runner(spec: ExecutorSpec, what: str = "job") -> Iterator[Runner]:
    """A `run(fn, jobs) -> [Outcome]` on one executor for several batches (a tune's trials share one cluster)."""
    if spec.kind == "processes":
        yield lambda fn, jobs: _run_pool(fn, jobs, spec, what)
    elif spec.kind == "dask":
        with dask_client(spec) as client:
            yield lambda fn, jobs: _run_dask(client, fn, jobs, spec, what)
    else:
        raise ExecutorError(f"executor '{spec.kind}' is not one of {', '.join(EXECUTORS)}")


def _run_pool(fn: Callable[[Any], Any], jobs: Sequence[Any], spec: ExecutorSpec, what: str) -> list[Outcome]:
    """A process pool with at most one job per worker in flight: a worker's death breaks the pool, which
    charges an attempt to the jobs in flight only, and a new pool takes the rest."""
    workers = min(spec.n_workers(), len(jobs))
    out: list[Outcome | None] = [None] * len(jobs)
    attempts = [0] * len(jobs)
    queue = deque(range(len(jobs)))
    with _bar(len(jobs), spec.progress, what) as bar:
        while queue:
            with concurrent.futures.ProcessPoolExecutor(max_workers=workers) as ex:
                _drain(ex, fn, jobs, queue, workers, attempts, out, bar)
    return [o for o in out if o is not None]


def _drain(ex: concurrent.futures.Executor, fn: Callable[[Any], Any], jobs: Sequence[Any], queue: deque[int],
           workers: int, attempts: list[int], out: list[Outcome | None], bar: Any) -> None:
    """Run queued jobs on `ex` until the queue is empty or the pool broke (jobs to retry go back in front)."""
    inflight: dict[concurrent.futures.Future, int] = {}
    broken = False
    while (queue and not broken) or inflight:
        while queue and not broken and len(inflight) < workers:
            i = queue.popleft()
            inflight[ex.submit(fn, jobs[i])] = i
        done, _ = concurrent.futures.wait(inflight, return_when=concurrent.futures.FIRST_COMPLETED)
        for f in done:
            i = inflight.pop(f)
            attempts[i] += 1
            exc = f.exception()
            broken = broken or isinstance(exc, concurrent.futures.process.BrokenProcessPool)
            if exc is not None and attempts[i] <= RETRIES:
                queue.appendleft(i)
                continue
            if isinstance(exc, concurrent.futures.process.BrokenProcessPool):
                exc = RuntimeError("its worker process died")
            out[i] = Outcome(f.result() if exc is None else None, None if exc is None else _why(exc), attempts[i])
            bar.update(1)


@contextlib.contextmanager
def dask_client(spec: ExecutorSpec) -> Iterator[Any]:
    """A Dask client: of the running scheduler `spec.scheduler`, or of a LocalCluster on the loopback
    (one single-threaded worker process per worker, no dashboard). ExecutorError if none can be had."""
    import dask
    from distributed import Client, LocalCluster

    # a job on a worker that died counts as failed once it was on RETRIES + 1 dead workers
    with dask.config.set({"distributed.scheduler.allowed-failures": RETRIES,
                          "distributed.comm.timeouts.connect": f"{CONNECT_TIMEOUT_S}s"}):
        if spec.scheduler:
            try:
                client = Client(spec.scheduler, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as exc:
                raise ExecutorError(f"cannot reach the Dask scheduler {spec.scheduler}: {_why(exc)}") from None
            with client:
                yield client
            return
        with LocalCluster(n_workers=spec.n_workers(), threads_per_worker=1, processes=True, host=LOOPBACK,
                          scheduler_port=0, dashboard_address=f"{LOOPBACK}:0",
                          worker_dashboard_address=f"{LOOPBACK}:0", silence_logs=logging.ERROR) as cluster, \
                Client(cluster) as client:
            yield client


def _run_dask(client: Any, fn: Callable[[Any], Any], jobs: Sequence[Any], spec: ExecutorSpec, what: str
              ) -> list[Outcome]:
    """The jobs as Dask tasks (retried once on an exception; the scheduler retries once on a lost worker)."""
    from distributed import as_completed

    futures = client.map(fn, list(jobs), pure=False, retries=RETRIES)
    index = {f.key: i for i, f in enumerate(futures)}
    out: list[Outcome | None] = [None] * len(jobs)
    with _bar(len(jobs), spec.progress, what) as bar:
        for f in as_completed(futures):
            i = index[f.key]
            if f.status == "finished":
                out[i] = Outcome(f.result())
            else:
                exc = f.exception()
                killed = type(exc).__name__ == "KilledWorker"
                out[i] = Outcome(None, "RuntimeError: its worker process died" if killed else _why(exc),
                                 RETRIES + 1)
            bar.update(1)
            f.release()
    return [o for o in out if o is not None]
