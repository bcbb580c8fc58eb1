"""The executor (tools/executor.py): a child dies with its parent, a task in a fresh process,
retries, the local cluster listening on 127.0.0.1 only, the Slurm cluster's job script."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import dask
import numpy as np
import psutil
import pytest

from taichi_dem.tools import executor

PARENT = """
import sys, time
from pathlib import Path
from taichi_dem.tools.executor import run_process
run_process([sys.executable, "-c", "import time; time.sleep(120)"], Path(sys.argv[1]),
            on_start=lambda pid: print(pid, flush=True))
"""


def _gone(pid: int, timeout: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.05)
    return False


def test_child_dies_with_its_parent(tmp_path):
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(tmp_path / "log.txt")],
                              stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    assert psutil.Process(child).ppid() == parent.pid
    parent.send_signal(signal.SIGKILL)
    parent.wait(timeout=30)
    assert _gone(child), "the child outlived its killed parent (no parent-death signal)"


def test_call_in_process(tmp_path):
    # module-level functions of an importable module: the child imports them by name
    assert executor.call_in_process(eval, "__import__('os').getpid()") != os.getpid()
    assert executor.call_in_process(sorted, [3, 1, 2]) == [1, 2, 3]
    with pytest.raises(executor.TaskFailed, match="exit 3"):
        executor.call_in_process(sys.exit, 3, log_path=tmp_path / "log.txt")


def _flaky(arg):
    """Fails (raises) until it has been called ``arg["fail"]`` times (counted in a file)."""
    executor.announce("start", name=arg["name"])
    marker = Path(arg["dir"]) / arg["name"]
    calls = int(marker.read_text()) + 1 if marker.exists() else 1
    marker.write_text(str(calls))
    if calls <= arg["fail"]:
        raise RuntimeError(f"{arg['name']} failing on call {calls}")
    return calls


def _timed(arg):
    """Sleeps ``arg["s"]`` s; returns (pid, start, end) (monotonic clock of this host)."""
    t0 = time.monotonic()
    time.sleep(arg["s"])
    return os.getpid(), t0, time.monotonic()


def _listening(pids) -> list[tuple[int, str, int]]:
    out = []
    for pid in pids:
        for c in psutil.Process(pid).net_connections(kind="inet"):
            if c.status == psutil.CONN_LISTEN:
                out.append((pid, c.laddr.ip, c.laddr.port))
    return out


def test_local_cluster_retries_and_listens_on_localhost_only(tmp_path):
    items = {"ok": dict(name="ok", dir=str(tmp_path), fail=0),
             "once": dict(name="once", dir=str(tmp_path), fail=1),
             "always": dict(name="always", dir=str(tmp_path), fail=99)}
    events = []
    with executor.Executor(workers=2) as ex:
        assert ex.n_workers() == 2
        # the quiet settings reach the worker processes (no profiler, slow monitor and tick)
        seen = ex.client.run(lambda: {k: dask.config.get(k) for k in executor.QUIET_WORKERS})
        assert list(seen.values()) == [executor.QUIET_WORKERS] * 2
        pids = [os.getpid(), *ex.client.run(os.getpid).values()]
        socks = _listening(pids)
        got = {o.key: o for o in ex.map(_flaky, items, retries=2, on_event=events.append)}
        # one long task first, then short ones: the short ones all run on the other worker
        # while the long one runs (a task is submitted when a thread is free, never queued
        # behind a busy worker), and never more than 2 at a time
        timed = {"long": {"s": 4.0}, **{f"short{i}": {"s": 0.2} for i in range(4)}}
        spans = {o.key: o.result for o in ex.map(_timed, timed)}
        if ex.cluster.dashboard_link:  # the dashboard needs bokeh (in the sweep extra)
            assert ex.cluster.dashboard_link.startswith(f"http://{executor.LOCALHOST}:")
    assert {(o.result, o.error, o.attempts) for k, o in got.items() if k != "always"} == {
        (1, None, 1), (2, None, 2)}
    assert got["always"].result is None and got["always"].attempts == 3
    assert "RuntimeError: always failing on call 3" in got["always"].error
    assert sorted(e["name"] for e in events) == ["always"] * 3 + ["ok"] + ["once"] * 2
    assert all(e["kind"] == "start" and e["pid"] in pids[1:] for e in events)
    long_pid, _, long_end = spans.pop("long")
    assert all(pid != long_pid and end < long_end for pid, _, end in spans.values()), spans
    edges = sorted([(t0, 1) for _, t0, _ in spans.values()] + [(t1, -1) for *_, t1 in spans.values()])
    assert max(np.cumsum([d for _, d in edges])) == 1  # the short ones one after another
    # scheduler, nannies, workers and dashboard: every listening socket on 127.0.0.1
    assert len({p for p, _, _ in socks}) == 3, socks  # the driver and both workers listen
    assert all(ip == executor.LOCALHOST for _, ip, _ in socks), socks


def test_security_needs_all_three(tmp_path):
    assert executor.security(None, None, None) is None
    with pytest.raises(ValueError, match="missing \\['--tls-key'\\]"):
        executor.security("ca.pem", "cert.pem", None)
    with pytest.raises(FileNotFoundError, match="--tls-ca-file"):
        executor.security(str(tmp_path / "ca.pem"), str(tmp_path / "c.pem"), str(tmp_path / "k.pem"))


def test_slurm_cluster_from_a_cluster_table():
    pytest.importorskip("dask_jobqueue")
    table = {"kind": "slurm", "jobs": 3, "queue": "compute", "account": "granular",
             "memory": "4GB", "walltime": "02:00:00", "job_extra_directives": ["--exclusive"],
             # this test only builds the job script: keep the scheduler it starts on 127.0.0.1
             "scheduler_options": {"host": executor.LOCALHOST, "dashboard_address": ":0"}}
    assert executor.check_cluster(table, "sweep.toml") is table
    cluster = executor.slurm_cluster(table, threads_per_run=4)
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    for line in ("#SBATCH -p compute", "#SBATCH -A granular", "#SBATCH --cpus-per-task=4",
                 "#SBATCH -t 02:00:00", "#SBATCH --exclusive", "--nthreads 1"):
        assert line in script, (line, script)
    for bad, needle in (({"kind": "pbs", "memory": "1GB"}, "allowed \"slurm\""),
                        ({"kind": "slurm"}, "memory is required"),
                        ({"kind": "slurm", "memory": "1GB", "jobs": 0}, "jobs = 0"),
                        ({"kind": "slurm", "memory": "1GB", "queues": "x"}, "unknown [cluster] key")):
        with pytest.raises(ValueError, match=None) as err:
            executor.check_cluster(bad, "sweep.toml")
        assert needle in str(err.value)


def _certificates(d: Path) -> dict[str, str]:
    """A private CA and one certificate signed by it (openssl), as in docs/sweeps.md."""
    def run(*args):
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", "/CN=dask-ca",
        "-keyout", "ca.key", "-out", "ca.pem")
    run("req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=dask", "-keyout", "dask.key",
        "-out", "dask.csr")
    run("x509", "-req", "-in", "dask.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
        "-CAcreateserial", "-days", "2", "-out", "dask.pem")
    return {"ca": str(d / "ca.pem"), "cert": str(d / "dask.pem"), "key": str(d / "dask.key")}


def test_tls_scheduler_and_worker(tmp_path):
    """The --tls-* path: a TLS scheduler and worker started as docs/sweeps.md shows, reached
    through the executor with the sweep's Security; a plain client is refused."""
    if subprocess.run(["which", "openssl"], capture_output=True).returncode != 0:
        pytest.skip("no openssl to make certificates")
    c = _certificates(tmp_path)
    tls = ["--tls-ca-file", c["ca"], "--tls-cert", c["cert"], "--tls-key", c["key"]]
    sched_file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    procs = [subprocess.Popen(dask + ["scheduler", "--protocol", "tls", "--host", "127.0.0.1",
                                      "--port", "0", "--no-dashboard", "--scheduler-file",
                                      str(sched_file), *tls],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 120
        while not sched_file.exists():
            assert procs[0].poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tls://127.0.0.1:")
        procs.append(subprocess.Popen(dask + ["worker", address, "--nthreads", "1", "--host",
                                              "127.0.0.1", "--no-dashboard", *tls],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        sec = executor.security(c["ca"], c["cert"], c["key"])
        with executor.Executor(scheduler=address, security=sec) as ex:
            ex.client.wait_for_workers(1, timeout=120)
            got = {o.key: o.result for o in ex.map(sorted, {"a": [3, 1, 2]})}
        assert got == {"a": [1, 2, 3]}
        from distributed import Client

        with pytest.raises(Exception):  # no certificate: no connection
            Client(address.replace("tls://", "tcp://"), timeout="3s")
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()
