"""Where simulations execute: one small interface, two backends.

An :class:`Executor` takes a picklable function and a list of jobs and yields ``(job, result)`` pairs as the
jobs complete (not in submission order). A job that raised yields its exception as the result, so one
broken job never stops a campaign. Backends:

* :class:`LocalExecutor` — a process pool on this machine (``--workers``, default = CPU cores).
* :class:`SerialExecutor` — this process, one job after another (cheap simulators, debugging).
* :class:`DaskExecutor` — a Dask ``distributed`` cluster: a running scheduler (``--scheduler tcp://host:8786``,
  workers started with ``dask worker tcp://host:8786 --nthreads 1``) or, with no address, a
  ``LocalCluster`` of single-threaded worker processes.

HPC clusters (Slurm, PBS, SGE, LSF): install ``dask-jobqueue`` and start a scheduler whose workers are batch
jobs, then pass its address::

    from dask_jobqueue import SLURMCluster
    cluster = SLURMCluster(cores=1, processes=1, memory="2GB", walltime="02:00:00")
    cluster.scale(jobs=20)              # 20 batch jobs, one LIGGGHTS run each at a time
    print(cluster.scheduler_address)    # -> cotton-calib run design.csv --executor dask --scheduler ADDR

(``PBSCluster`` etc. work the same way.) Every worker needs ``liggghts`` on its PATH and the output folder
on a shared file system.

Adding a backend: subclass :class:`Executor`, implement ``as_completed(fn, jobs)`` (yield ``(job, result)``
with exceptions as results) and ``close()``, set ``workers``, and register it in :func:`make_executor`; if
its workers are other machines, override ``check(fn)`` to run the pre-flight check there.
"""

from __future__ import annotations

import os
import re
from abc import ABC, abstractmethod
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Callable, Iterable, Iterator

from ..errors import SolverError, plain


class Executor(ABC):
    """Run independent jobs; yield results as they complete."""

    workers: int = 1
    name: str = "executor"

    @abstractmethod
    def as_completed(self, fn: Callable[[Any], Any], jobs: Iterable[Any]) -> Iterator[tuple[Any, Any]]:
        """Submit ``fn(job)`` for every job; yield ``(job, result_or_exception)`` in completion order."""

    def check(self, fn: Callable[[], Any]) -> None:
        """Run the pre-flight check ``fn()`` where the jobs will run (e.g. is the solver on PATH there); it
        raises to refuse the campaign before any job starts. Here: in this process, on this machine."""
        fn()

    def close(self) -> None:
        """Release workers (idempotent)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class SerialExecutor(Executor):
    """One job after another in this process: for simulations too cheap for a process pool (the analytic
    stand-in), and for debugging (a breakpoint in a job is reached)."""

    name = "serial"

    def as_completed(self, fn, jobs):
        for job in jobs:
            try:
                yield job, fn(job)
            except Exception as exc:  # a crashed job is a result
                yield job, exc


class LocalExecutor(Executor):
    """A pool of worker processes on this machine."""

    name = "local"

    def __init__(self, workers: int | None = None):
        self.workers = max(1, int(workers or os.cpu_count() or 1))
        self._pool: ProcessPoolExecutor | None = None

    def as_completed(self, fn, jobs):
        jobs = list(jobs)
        if not jobs:
            return
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.workers)
        futures = {self._pool.submit(fn, job): job for job in jobs}
        try:
            for fut in as_completed(futures):
                job = futures[fut]
                try:
                    yield job, fut.result()
                except Exception as exc:  # a crashed job is a result
                    yield job, exc
        finally:
            for fut in futures:
                fut.cancel()

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class DaskExecutor(Executor):
    """Dask distributed: connect to ``scheduler`` or start a LocalCluster of ``workers`` processes."""

    name = "dask"

    def __init__(self, scheduler: str | None = None, workers: int | None = None):
        try:
            from distributed import Client, LocalCluster
        except ImportError:  # the dask extra is not installed
            raise SolverError("the dask executor needs Dask: pip install 'cotton-calib[dask]'") from None
        self._cluster = None
        self._remote = bool(scheduler)
        if scheduler:
            check_scheduler_address(scheduler)
        try:
            if scheduler:
                self._client = Client(scheduler, timeout="20s")
            else:
                n = max(1, int(workers or os.cpu_count() or 1))
                self._cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                             dashboard_address=None)
                self._client = Client(self._cluster)
        except (OSError, ValueError, TypeError) as exc:  # refused, timed out, or an address Dask cannot parse
            raise SolverError(f"cannot reach Dask scheduler {plain(scheduler)}: "
                              f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
        info = self._client.scheduler_info()
        self.workers = max(1, sum(w.get("nthreads", 1) for w in info.get("workers", {}).values()))

    def check(self, fn):
        """On every worker of a running scheduler (they may be other machines); here for a LocalCluster."""
        if not self._remote:
            return fn()
        self._client.run(fn)  # the first worker's exception is raised here

    def as_completed(self, fn, jobs):
        from distributed import as_completed as dask_as_completed

        jobs = list(jobs)
        if not jobs:
            return
        futures = [self._client.submit(fn, job, pure=False) for job in jobs]
        index = {f.key: job for f, job in zip(futures, jobs)}
        try:
            for fut in dask_as_completed(futures):
                job = index[fut.key]
                try:
                    yield job, fut.result()
                except Exception as exc:
                    yield job, exc
        finally:
            for f in futures:
                f.cancel()

    def close(self):
        if getattr(self, "_client", None) is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None


#: a scheduler address: [protocol://]host:port (host a name, an IPv4 address or a bracketed IPv6 address)
_ADDRESS = re.compile(r"^(?:(?:tcp|tls|ucx|ws|wss)://)?(?:[A-Za-z0-9_.-]+|\[[0-9A-Fa-f:.]+\]):\d{1,5}/?$")


def check_scheduler_address(address: str) -> str:
    """Refuse (one ``SolverError``) a Dask scheduler address that is not ``[protocol://]host:port``."""
    if not isinstance(address, str) or not _ADDRESS.match(address.strip()):
        raise SolverError(f"--scheduler = {plain(address)}; allowed: a Dask scheduler address "
                          f"[tcp://]HOST:PORT, e.g. tcp://10.0.0.5:8786")
    return address


def make_executor(kind: str = "local", workers: int | None = None, scheduler: str | None = None) -> Executor:
    """Build an executor by name: ``local``, ``dask`` or ``serial``."""
    if kind == "local":
        return LocalExecutor(workers)
    if kind == "serial":
        return SerialExecutor()
    if kind == "dask":
        return DaskExecutor(scheduler, workers)
    raise SolverError(f"executor = {plain(kind)}; allowed: local, dask, serial")
