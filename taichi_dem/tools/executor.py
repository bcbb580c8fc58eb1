"""The one way taichi-dem runs many independent jobs: Dask distributed (``taichi-dem sweep`` and
``taichi-dem study`` both go through :class:`Executor`).

Where the workers come from (docs/sweeps.md):

* default: a ``distributed.LocalCluster`` of single-threaded worker processes, one per core (or
  ``workers``), whose scheduler, nannies, workers and dashboard listen on 127.0.0.1 only;
* ``scheduler="tcp://HOST:PORT"`` (or ``tls://``, with ``security``): a running scheduler whose
  workers (``dask worker ADDRESS --nthreads 1``, on machines sharing the file system) do the work;
* a ``[cluster]`` table of a sweep file with ``kind = "slurm"``: a dask-jobqueue
  ``SLURMCluster`` (optional extra ``taichi-dem[slurm]``), ``jobs`` Slurm jobs of one
  single-threaded worker each, ``job_cpu`` = the threads of one run.

A task is a module-level function run in a worker process. One that simulates starts the
simulation as a child process (:func:`run_process`: one ``ti.init`` per process, and Taichi's
kernel cache never sees two configs) that the kernel kills when the worker dies (Linux
parent-death signal), so a killed worker leaves no orphan writer behind.

Retries (:meth:`Executor.map`): a task that raises, or whose worker died, is submitted again up
to ``retries`` times (the sweep's task resumes its run from the last snapshot). The local
cluster's scheduler is told ``allowed_failures = 0`` so that a dead worker reaches this one
retry count; an external scheduler also retries on its own (its ``allowed-failures``, Dask's
default 3) before it reports a task as failed.

Tasks report to the driver with :func:`announce` (Dask's event log, topic ``taichi-dem``).
"""

from __future__ import annotations

import ctypes
import inspect
import logging
import os
import pickle
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

LOCALHOST = "127.0.0.1"
TOPIC = "taichi-dem"
_PR_SET_PDEATHSIG = 1  # linux/prctl.h
# [cluster] keys that are ours, not dask-jobqueue's
CLUSTER_OWN = {"kind": "cluster kind: \"slurm\"", "jobs": "number of Slurm jobs (workers)"}
# SLURMCluster parameters a [cluster] table may not set (deprecated, or set by the executor)
_CLUSTER_SKIP = {"self", "base_class_kwargs", "extra", "env_extra", "job_extra", "project",
                 "loop", "asynchronous", "job_cls", "job_kwargs", "scheduler", "name",
                 "config_name", "n_workers", "security"}


class TaskFailed(RuntimeError):
    """A task's child process failed in a way a retry may mend (killed, crashed)."""


@dataclass
class Outcome:
    """What became of one task: ``result`` (its return value) or ``error`` (text), and the number
    of times it was submitted."""

    key: str
    result: Any
    error: str | None
    attempts: int


# ----------------------------------------------------------------------------- worker side
def announce(kind: str, **data) -> None:
    """Tell the driver (``on_event`` of :meth:`Executor.map`) something from inside a task:
    ``{"kind": kind, **data}`` with the worker's host and pid added."""
    from distributed import get_worker

    get_worker().log_event(TOPIC, {"kind": kind, "host": socket.gethostname(), "pid": os.getpid(),
                                   **data})


def _parent_death_signal(parent: int) -> Callable[[], None]:
    """preexec_fn: SIGKILL this child when the thread that started it dies (PR_SET_PDEATHSIG);
    exits at once if the parent is already gone (the race before prctl)."""
    prctl = ctypes.CDLL(None, use_errno=True).prctl

    def arm() -> None:
        prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() != parent:
            os._exit(1)
    return arm


def run_process(argv: list[str], log_path: Path, on_start: Callable[[int], None] | None = None
                ) -> tuple[int, float, str]:
    """Run ``argv`` as a child that dies with this process, its stdout and stderr appended to
    ``log_path``; returns (exit code, negative for a signal; wall time in s; the last line it
    printed)."""
    log_path = Path(log_path)
    with open(log_path, "ab") as log:
        log.write(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(argv)}\n".encode())
        log.flush()
        start = log.tell()
        t0 = time.perf_counter()
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                preexec_fn=_parent_death_signal(os.getpid()))
        if on_start is not None:
            on_start(proc.pid)
        rc = proc.wait()
        wall = time.perf_counter() - t0
    with open(log_path, "rb") as log:
        log.seek(start)
        lines = [ln for ln in log.read().decode(errors="replace").splitlines() if ln.strip()]
    return rc, wall, lines[-1] if lines else ""


def call_in_process(func: Callable, arg: Any, log_path: Path | None = None) -> Any:
    """``func(arg)`` in a fresh child process (:func:`run_process`; ``func`` a module-level
    function, ``arg`` and the result picklable). TaskFailed if the child does not finish."""
    with tempfile.TemporaryDirectory(prefix="taichi_dem_task_") as tmp:
        src, dst = Path(tmp) / "in.pkl", Path(tmp) / "out.pkl"
        src.write_bytes(pickle.dumps((func, arg)))
        log = Path(log_path) if log_path is not None else Path(tmp) / "log.txt"
        rc, _, last = run_process([sys.executable, "-m", "taichi_dem.tools.executor", "call",
                                   str(src), str(dst)], log)
        if rc != 0 or not dst.exists():
            raise TaskFailed(f"{func.__module__}.{func.__qualname__}: child process exit {rc}: {last}")
        return pickle.loads(dst.read_bytes())


# ----------------------------------------------------------------------------- clusters
def security(ca_file: str | None, cert: str | None, key: str | None):
    """A ``distributed.security.Security`` for TLS from PEM files, or None if none is given;
    ValueError naming what is missing when only some are."""
    given = {"--tls-ca-file": ca_file, "--tls-cert": cert, "--tls-key": key}
    if not any(given.values()):
        return None
    missing = [k for k, v in given.items() if not v]
    if missing:
        raise ValueError(f"TLS needs all of --tls-ca-file, --tls-cert and --tls-key; missing {missing}")
    for opt, path in given.items():
        if not Path(path).is_file():
            raise FileNotFoundError(f"{opt} {path}: no such file")
    from distributed.security import Security

    return Security(tls_ca_file=ca_file, tls_client_cert=cert, tls_client_key=key,
                    require_encryption=True)


def cluster_keys() -> dict[str, str]:
    """The keys a ``[cluster]`` table may hold: ours and dask-jobqueue's SLURMCluster parameters
    (ValueError naming the extra to install when dask-jobqueue is missing)."""
    try:
        from dask_jobqueue.core import Job, JobQueueCluster
        from dask_jobqueue.slurm import SLURMJob
    except ImportError:
        raise ValueError("a [cluster] table needs dask-jobqueue: pip install 'taichi-dem[slurm]'") from None
    keys = dict(CLUSTER_OWN)
    for fn in (SLURMJob.__init__, Job.__init__, JobQueueCluster.__init__):
        for name in inspect.signature(fn).parameters:
            if name not in _CLUSTER_SKIP and not name.startswith("_"):
                keys.setdefault(name, "dask-jobqueue SLURMCluster parameter")
    return keys


def check_cluster(table: dict, where: str) -> dict:
    """Validate a ``[cluster]`` table (kind, jobs, SLURMCluster keys, memory given); returns it."""
    allowed = cluster_keys()
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ValueError(f"{where}: unknown [cluster] key(s) {unknown}; allowed: {sorted(allowed)}")
    if table.get("kind") != "slurm":
        raise ValueError(f"{where}: [cluster] kind = {table.get('kind')!r}: allowed \"slurm\"")
    jobs = table.get("jobs", 1)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"{where}: [cluster] jobs = {jobs!r}: must be an integer >= 1")
    if "memory" not in table:
        raise ValueError(f"{where}: [cluster] memory is required (memory of one job, e.g. \"4GB\")")
    return table


def slurm_cluster(table: dict, threads_per_run: int, security=None):
    """A dask-jobqueue SLURMCluster from a checked ``[cluster]`` table: each job one worker of one
    thread (``cores = processes = 1``) that reserves ``job_cpu = threads_per_run`` CPUs, unless
    the table sets these itself. Not scaled yet (``.scale(jobs)``)."""
    from dask_jobqueue import SLURMCluster

    kwargs = {k: v for k, v in table.items() if k not in CLUSTER_OWN}
    kwargs.setdefault("cores", 1)
    kwargs.setdefault("processes", 1)
    kwargs.setdefault("job_cpu", threads_per_run)
    if security is not None:
        kwargs.update(security=security, protocol="tls://")
    return SLURMCluster(**kwargs)


# Dask settings of the local cluster. Its workers only wait on run processes, so the statistical
# profiler (a stack sample every 10 ms), the 500 ms system monitor, the 20 ms event-loop tick and
# work stealing buy nothing: measured on the 2-core development machine, a driver with 2 idle
# workers spent 6.1 CPU s per 30 s wall with Dask's defaults (20 % of a core, taken from the
# runs) and 1.6 CPU s with these (tests/test_executor.py checks they reach the workers).
QUIET_WORKERS = {"distributed.worker.profile.enabled": False,
                 "distributed.admin.system-monitor.interval": "2s",
                 "distributed.admin.tick.interval": "1s",
                 "distributed.scheduler.work-stealing": False}


class Executor:
    """A Dask client and, unless ``scheduler`` is given, the cluster it owns (module docstring).

    ``workers``: local worker processes (default ``os.cpu_count() // threads_per_task``) or, with
    ``cluster``, the number of Slurm jobs (default the table's ``jobs``); ``security``: TLS
    (:func:`security`) for ``scheduler`` or the Slurm cluster. Use as a context manager.
    """

    def __init__(self, scheduler: str | None = None, workers: int | None = None,
                 cluster: dict | None = None, security=None, threads_per_task: int = 1):
        if scheduler and cluster:
            raise ValueError("give either a scheduler address or a [cluster] table, not both")
        self.scheduler = scheduler
        self.workers = workers
        self.cluster_table = cluster
        self.security = security
        self.threads_per_task = threads_per_task
        self.client = None
        self.cluster = None
        self._config = None
        self.started_s = float("nan")  # wall time to start the cluster and connect, s

    def __enter__(self) -> "Executor":
        from distributed import Client, LocalCluster

        t0 = time.perf_counter()
        quiet = logging.ERROR
        if self.scheduler:
            self.client = Client(self.scheduler, security=self.security, timeout="30s")
        elif self.cluster_table is not None:
            self.cluster = slurm_cluster(self.cluster_table, self.threads_per_task, self.security)
            self.cluster.scale(self.workers or self.cluster_table.get("jobs", 1))
            self.client = Client(self.cluster)
        else:
            n = self.workers or max(1, (os.cpu_count() or 1) // self.threads_per_task)
            import dask

            self._config = dask.config.set(QUIET_WORKERS)  # the workers get it from their nanny
            self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                        host=LOCALHOST, dashboard_address=f"{LOCALHOST}:0",
                                        scheduler_kwargs={"allowed_failures": 0},
                                        silence_logs=quiet)
            self.client = Client(self.cluster)
        self.started_s = time.perf_counter() - t0
        return self

    def __exit__(self, *exc) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        if self._config is not None:
            self._config.__exit__(None, None, None)
        self.client = self.cluster = None

    def n_workers(self) -> int:
        """Workers connected now."""
        return len(self.client.scheduler_info(n_workers=-1)["workers"])

    def describe(self) -> str:
        """Where the tasks run, in words (for the log)."""
        dash = getattr(self.cluster or self.client, "dashboard_link", "")
        where = (f"scheduler {self.scheduler}" if self.scheduler else
                 "Slurm cluster (dask-jobqueue)" if self.cluster_table is not None else
                 f"local cluster on {LOCALHOST}")
        return f"{where}, {self.n_workers()} workers" + (f", dashboard {dash}" if dash else "")

    def threads(self) -> int:
        """Worker threads connected now (at least 1: a scheduler without workers yet)."""
        return max(1, sum(self.client.nthreads().values()))

    def map(self, fn: Callable, items: dict[str, Any], retries: int = 0,
            on_event: Callable[[dict], None] | None = None, poll_s: float = 0.2,
            recount_s: float = 5.0) -> Iterator[Outcome]:
        """Run ``fn(item)`` for every item on the workers (in the order given, earlier first);
        yield an :class:`Outcome` per key as each finishes. A failed task (an exception, a dead
        worker) is submitted again up to ``retries`` times, before any item not yet started.
        ``on_event(msg)`` gets every :func:`announce` message, in the calling thread.

        No more tasks are in flight than the cluster has worker threads (counted again every
        ``recount_s`` s, so workers that join are used): a task is submitted when a thread is
        free for it. Submitting all at once lets Dask assign each task to a worker at once (every
        task is its own task group, so none is queued on the scheduler), and it does not move
        them later: measured, 8 runs submitted while both workers of a scheduler were busy all
        went to one of them, the other idle for the rest of the sweep."""
        from distributed import as_completed

        events: queue.Queue = queue.Queue()
        self.client.subscribe_topic(TOPIC, lambda ev: events.put(ev[1]))
        attempts = {key: 0 for key in items}
        rank = {key: len(items) - i for i, key in enumerate(items)}
        waiting = list(items)  # not yet submitted, in order (retries go first)
        futures: dict = {}
        ac = as_completed()
        slots = {"n": self.threads(), "at": time.monotonic()}

        def top_up():
            if time.monotonic() - slots["at"] > recount_s:
                slots["n"], slots["at"] = self.threads(), time.monotonic()
            while waiting and len(futures) < slots["n"]:
                key = waiting.pop(0)
                attempts[key] += 1
                fut = self.client.submit(fn, items[key], key=f"{key}-{uuid.uuid4().hex[:8]}",
                                         priority=rank[key], pure=False)
                futures[fut] = key
                ac.add(fut)

        def drain():
            while on_event is not None and not events.empty():
                on_event(events.get())

        try:
            while futures or waiting:
                top_up()
                if not ac.has_ready():
                    drain()
                    time.sleep(poll_s)
                    continue
                fut = next(ac)
                key = futures.pop(fut)
                drain()
                try:
                    result = fut.result()
                except Exception as exc:  # the task raised, or its worker died (KilledWorker)
                    fut.release()
                    if attempts[key] <= retries:
                        waiting.insert(0, key)
                        continue
                    yield Outcome(key, None, f"{type(exc).__name__}: {exc}", attempts[key])
                    continue
                # a result is kept on its worker while a future refers to it, and Dask runs
                # the task again if that worker dies: let go of it at once
                fut.release()
                top_up()  # the next task starts before the caller handles this outcome
                yield Outcome(key, result, None, attempts[key])
            time.sleep(poll_s)  # events of the last tasks may still be on their way
            drain()
        finally:
            self.client.unsubscribe_topic(TOPIC)
            for fut in futures:
                fut.cancel()


def _call_main(src: str, dst: str) -> None:
    func, arg = pickle.loads(Path(src).read_bytes())
    Path(dst).write_bytes(pickle.dumps(func(arg)))


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "call":
        _call_main(sys.argv[2], sys.argv[3])
    else:
        raise SystemExit("usage: python -m taichi_dem.tools.executor call IN.pkl OUT.pkl")
