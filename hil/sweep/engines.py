"""Where the runs of a sweep execute. Every engine runs each job in a runner process
(hil/sweep/runner.py) and returns the same rows in job order, so results depend on the
spec and seed only.

- ``local``: one runner per core of this machine (threads feed them; the default).
- ``dask``: dask.distributed (``pip install balbot[cluster]``): a scheduler at
  ``--address``, or a LocalCluster started here. Each Dask worker process keeps one runner.

A runner that dies mid-run (killed, crashed) costs a retry (``retries`` per run) on a
fresh runner; Dask also reschedules the tasks of a worker that died. A run over its time
limit is killed and reported (status ``timeout``), not retried: it would hang again.

To add an engine (e.g. Ray): a class with ``run(jobs, timeout, retries, on_done)`` that
calls :func:`execute` for each job somewhere, registered in ENGINES.
"""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Callable, Sequence
from typing import Any

from balbot.hil.batch import run_one
from balbot.hil.lockstep import Job
from balbot.hil.sweep.runner import Runner, RunnerDied, RunTimeout

__all__ = ["ENGINES", "EngineError", "LocalEngine", "DaskEngine", "InProcess", "execute",
           "make_engine"]

OnDone = Callable[[int, dict[str, Any]], None]


class EngineError(RuntimeError):
    """The engine cannot start (missing extra, unreachable scheduler)."""


def execute(runner: Runner, job: Job, timeout: float, retries: int) -> dict[str, Any]:
    """One job on ``runner``: its row, with ``status`` and ``attempts`` set."""
    attempts = 0
    while True:
        attempts += 1
        try:
            row = runner.run(job, timeout)
            row["status"] = "ok"
        except RunTimeout as exc:
            row = {"status": f"timeout: {exc}"}
        except RunnerDied as exc:
            if attempts <= retries:
                continue
            row = {"status": f"lost: {exc} after {attempts} attempts"}
        except RuntimeError as exc:
            row = {"status": f"error: {exc}"}
        row["attempts"] = attempts
        return row


class InProcess:
    """An engine that runs jobs here, one after another (replays, tests)."""

    # timeout, retries, on_done: the engines' interface; runs here are not timed or retried
    def run(self, jobs: list[Job], timeout: float, retries: int,  # noqa: ARG002
            on_done: Any = None) -> list[dict[str, Any]]:  # noqa: ARG002
        rows = []
        for j in jobs:
            try:
                row = {**run_one(j), "status": "ok"}
            except Exception as exc:  # noqa: BLE001 - as execute() reports a run's error
                row = {"status": f"error: {exc}"}
            rows.append({**row, "attempts": 1})
        return rows


class LocalEngine:
    name = "local"

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        if address:
            raise EngineError("--address is for a distributed engine (--engine dask)")
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.runners = [Runner() for _ in range(self.workers)]

    def pids(self, busy: bool = False) -> list[int]:
        """The runner processes (``busy``: those running a job now)."""
        return [p for r in self.runners if (p := r.pid) is not None and (r.busy or not busy)]

    def run(self, jobs: Sequence[Job], timeout: float, retries: int,
            on_done: OnDone | None = None) -> list[dict[str, Any]]:
        todo: queue.Queue[int] = queue.Queue()
        for i in range(len(jobs)):
            todo.put(i)
        rows: list[dict[str, Any] | None] = [None] * len(jobs)
        lock = threading.Lock()
        errors: list[BaseException] = []

        def feed(runner: Runner) -> None:
            try:
                while True:
                    try:
                        i = todo.get_nowait()
                    except queue.Empty:
                        return
                    row = execute(runner, jobs[i], timeout, retries)
                    rows[i] = row
                    if on_done:
                        with lock:
                            on_done(i, row)
            except BaseException as exc:  # noqa: BLE001 - re-raised by the caller's thread
                errors.append(exc)

        threads = [threading.Thread(target=feed, args=(r,), daemon=True)
                   for r in self.runners[:min(self.workers, len(jobs))]]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if errors:
            raise errors[0]
        return [r for r in rows if r is not None]

    def close(self) -> None:
        for r in self.runners:
            r.close()

    def __enter__(self) -> LocalEngine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- dask ---------------------------------------------------------------------------------
_RUNNERS = threading.local()


def _dask_task(job: Job, timeout: float, retries: int) -> dict[str, Any]:
    runner = getattr(_RUNNERS, "runner", None)
    if runner is None:
        runner = _RUNNERS.runner = Runner()
    return execute(runner, job, timeout, retries)


def _dask_chunk(jobs: list[Job], timeout: float, retries: int) -> list[dict[str, Any]]:
    return [_dask_task(job, timeout, retries) for job in jobs]


def _runner_pid() -> int | None:
    runner = getattr(_RUNNERS, "runner", None)
    return runner.pid if runner else None


class DaskEngine:
    name = "dask"
    chunk = 4           # jobs per task at most

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise EngineError("the dask engine needs dask.distributed: "
                              "pip install 'balbot[cluster]'") from None
        self.cluster = None
        try:
            if address:
                self.client = Client(address, timeout="20s")
            else:
                self.cluster = LocalCluster(n_workers=max(1, workers or os.cpu_count() or 1),
                                            threads_per_worker=1, processes=True,
                                            dashboard_address=None)
                self.client = Client(self.cluster)
        except OSError as exc:
            raise EngineError(f"cannot reach the Dask scheduler {address}: {exc}") from None

    def worker_pids(self) -> dict[str, int]:
        return self.client.run(os.getpid)

    def runner_pids(self) -> dict[str, int | None]:
        return self.client.run(_runner_pid)

    def run(self, jobs: Sequence[Job], timeout: float, retries: int,
            on_done: OnDone | None = None) -> list[dict[str, Any]]:
        from distributed import as_completed

        # Tasks of up to CHUNK consecutive jobs on the worker's runner: a task costs the
        # scheduler and the worker some ms (a run is ~60 ms), and at least 4 tasks per
        # worker and short chunks keep the load balanced to the end. A lost task is
        # rescheduled whole.
        n, workers = len(jobs), max(1, sum(self.client.nthreads().values()))
        size = max(1, min(self.chunk, n // (4 * workers)))
        chunks = [list(range(i, min(n, i + size))) for i in range(0, n, size)]
        futs = [self.client.submit(_dask_chunk, [jobs[i] for i in c], timeout, retries,
                                   pure=False, retries=retries) for c in chunks]
        index = {f.key: k for k, f in enumerate(futs)}
        rows: list[dict[str, Any] | None] = [None] * n
        for fut in as_completed(futs):
            chunk = chunks[index[fut.key]]
            try:
                done = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker after repeated deaths
                done = [{"status": f"lost: {type(exc).__name__}: {exc}", "attempts": 0}
                        for _ in chunk]
            for i, row in zip(chunk, done, strict=True):
                rows[i] = row
                if on_done:
                    on_done(i, row)
        return [r for r in rows if r is not None]

    def close(self) -> None:
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()

    def __enter__(self) -> DaskEngine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


ENGINES: dict[str, Any] = {"local": LocalEngine, "dask": DaskEngine}


def make_engine(name: str, workers: int | None = None, address: str | None = None) -> Any:
    if name not in ENGINES:
        raise EngineError(f"unknown engine {name!r}; known: {', '.join(ENGINES)}")
    return ENGINES[name](workers, address)
