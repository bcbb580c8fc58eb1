"""``taichi-dem sweep`` end to end (issue 11): a 2 x 2 sweep on a local cluster of 2 workers, one
worker SIGKILLed mid-run; every run equals the same config run alone with ``taichi-dem run``,
bitwise; a second invocation restarts nothing; ``taichi-dem ensemble`` on the result; the same
run through an external ``dask scheduler`` / ``dask worker`` pair.

Tiny runs (N = 100, two load steps from a dense start) so the module takes ~3 minutes on 2 cores.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from scipy import stats as sps

from taichi_dem import config as config_mod
from taichi_dem.analysis.results import read_cells
from taichi_dem.storage.reader import RunReader

CLI = [sys.executable, "-m", "taichi_dem.cli"]
BASE = """
[system]
n = 100
packing_fraction = 0.45
seed = 3
[loading]
P_star = [0.5, 1.0]
window = 500
max_steps = 200000
[output]
snapshot_every = 2000
frame_every = 0
render = false
"""
SWEEP = """
base = "base.toml"
[grid]
"physics.friction" = [0.5, 10.0]
"system.seed" = [1, 2]
"""
RUNS = {"friction=0.5_seed=1": (0.5, 1), "friction=0.5_seed=2": (0.5, 2),
        "friction=10_seed=1": (10.0, 1), "friction=10_seed=2": (10.0, 2)}
VICTIM = "friction=10_seed=2"  # its worker is SIGKILLed mid-run
TIMEOUT = 900


def _table(run_dir: Path) -> dict:
    with RunReader(run_dir / "run.h5") as r:
        return r.load_steps()


def _snapshots(path: Path) -> tuple[int, int]:
    """(complete snapshots, load steps) of a run file being written (0, 0 if unreadable yet)."""
    try:
        with RunReader(path) as r:
            return r.n_snapshots, r.n_load_steps
    except (OSError, ValueError):
        return 0, 0


def _kill_worker_of(run_dir: Path) -> int | None:
    """SIGKILL the Dask worker process whose child runs ``run_dir``; its pid, or None."""
    for p in psutil.process_iter(["cmdline"]):
        cmd = p.info["cmdline"] or []
        if "taichi_dem.cli" in cmd and "run" in cmd and str(run_dir) in cmd:
            worker = p.parent()
            worker.send_signal(signal.SIGKILL)
            return worker.pid
    return None


def _fingerprint(run_dir: Path) -> tuple:
    path = run_dir / "run.h5"
    st = path.stat()
    return st.st_size, st.st_mtime_ns, hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """The swept directory, the reference runs (each config alone) and what the kill did."""
    root = tmp_path_factory.mktemp("sweep")
    (root / "base.toml").write_text(BASE)
    (root / "sweep.toml").write_text(SWEEP)
    out = root / "out"
    proc = subprocess.Popen(CLI + ["sweep", str(root / "sweep.toml"), "--out", str(out),
                                   "--workers", "2", "--retries", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    victim = (out / "runs" / VICTIM).resolve()
    killed = None
    deadline = time.monotonic() + TIMEOUT
    while proc.poll() is None and time.monotonic() < deadline:
        if killed is None:
            snaps, steps = _snapshots(victim / "run.h5")
            assert steps == 0, "the victim finished its first load step before the kill"
            if snaps >= 3:
                pid = _kill_worker_of(victim)
                if pid is not None:
                    killed = dict(worker=pid, snapshots_before=snaps)
        time.sleep(0.1)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr[-4000:]
    assert killed is not None, "never caught the victim run mid-run"
    # the same configs run alone, built here from the base and the overrides
    ref = root / "ref"
    ref.mkdir()
    base = config_mod.load(root / "base.toml")
    jobs = []
    for name, (mu, seed) in RUNS.items():
        cfg = base.replace(physics={"friction": mu}, system={"seed": seed})
        assert config_mod.load(out / "runs" / name / "config.toml") == cfg
        (ref / f"{name}.toml").write_text(cfg.to_toml())
        jobs.append(subprocess.Popen(CLI + ["run", str(ref / f"{name}.toml"), "--out",
                                            str(ref / name), "--quiet"],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        if len(jobs) == 2:  # two at a time on the two cores
            for j in jobs:
                assert j.wait(timeout=TIMEOUT) == 0, j.stderr.read()[-3000:]
            jobs = []
    return dict(root=root, out=out, ref=ref, killed=killed, stderr=stderr)


def test_every_run_equals_the_run_alone_bitwise(swept):
    out, ref = swept["out"], swept["ref"]
    for name in RUNS:
        got, want = _table(out / "runs" / name), _table(ref / name)
        assert set(got) == set(want) and len(want["index"]) == 2
        for col in want:
            if col != "wall_s":
                assert got[col].dtype == want[col].dtype
                assert np.array_equal(got[col], want[col], equal_nan=True), (name, col)


def test_killed_worker_task_retried_and_resumed(swept):
    out = swept["out"]
    manifest = json.loads((out / "manifest.json").read_text())
    runs = {r["name"]: r for r in manifest["runs"]}
    assert {n: r["status"] for n, r in runs.items()} == {n: "done" for n in RUNS}
    assert runs[VICTIM]["attempts"] == 2
    assert all(r["attempts"] == 1 for n, r in runs.items() if n != VICTIM)
    victim = out / "runs" / VICTIM
    log = (victim / "log.txt").read_text()
    assert log.count("resumed from snapshot") == 1
    step = int(log.split("resumed from snapshot at step ")[1].split()[0])
    assert step >= 3 * 2000 and step % 2000 == 0  # it lost only the steps since its snapshot
    assert (victim / "sweep.log").read_text().count("--- ") == 2
    assert manifest["sweep_text"] == SWEEP and manifest["base_text"] == BASE
    assert runs[VICTIM]["steps"] == int(_table(victim)["steps"].sum())
    assert runs[VICTIM]["load_steps"] == 2 and runs[VICTIM]["host"]


def test_sweep_csv_has_every_row(swept):
    out = swept["out"]
    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 * 2
    cols = list(rows[0])
    assert cols[:3] == ["run", "physics.friction", "system.seed"]
    for name, (mu, seed) in RUNS.items():
        mine = [r for r in rows if r["run"] == name]
        table = _table(swept["ref"] / name)
        assert [float(r["physics.friction"]) for r in mine] == [mu, mu]
        assert [int(r["system.seed"]) for r in mine] == [seed, seed]
        for c in table:
            if c != "wall_s":
                assert [float(r[c]) for r in mine] == [float(v) for v in table[c]], (name, c)


def test_second_invocation_restarts_nothing(swept):
    out = swept["out"]
    before = {n: _fingerprint(out / "runs" / n) for n in RUNS}
    logs = {n: (out / "runs" / n / "sweep.log").read_text() for n in RUNS}
    res = subprocess.run(CLI + ["sweep", str(swept["root"] / "sweep.toml"), "--out", str(out),
                                "--workers", "2"], capture_output=True, text=True, timeout=TIMEOUT)
    assert res.returncode == 0, res.stderr[-3000:]
    last = json.loads((out / "manifest.json").read_text())["invocations"][-1]
    assert last["submitted"] == 0 and last["skipped_done"] == 4 and "executor" not in last
    assert "4 runs, 0 to run, 4 already done\n" in (out / "sweep.log").read_text()
    assert {n: _fingerprint(out / "runs" / n) for n in RUNS} == before
    assert {n: (out / "runs" / n / "sweep.log").read_text() for n in RUNS} == logs


def _ci(values) -> tuple[float, float, float]:
    v = np.asarray(values, dtype=float)
    lo, hi = sps.t.interval(0.95, len(v) - 1, loc=v.mean(), scale=sps.sem(v))
    return float(v.mean()), float(v.std(ddof=1)), float((hi - lo) / 2)


def test_ensemble_of_the_sweep(swept, tmp_path):
    out, ref = swept["out"], swept["ref"]
    res = subprocess.run(CLI + ["ensemble", str(out), "--json"], capture_output=True, text=True,
                         timeout=TIMEOUT)
    assert res.returncode == 0, res.stderr[-3000:]
    lines = [json.loads(x) for x in res.stdout.splitlines()]
    groups = {(d["group"], d["load_step"]): d for d in lines if "group" in d}
    assert set(groups) == {(g, k) for g in ("friction=0.5", "friction=10") for k in (0, 1)}
    for (g, k), d in groups.items():
        names = [n for n in RUNS if n.startswith(g + "_")]
        assert d["runs"] == 2 and d["P_star"] == [0.5, 1.0][k]
        for q in ("e", "z", "z_without_rattlers"):
            mean, std, ci = _ci([_table(ref / n)[q][k] for n in names])
            assert d[q]["n"] == 2
            assert d[q]["mean"] == pytest.approx(mean, rel=1e-12)
            assert d[q]["std"] == pytest.approx(std, rel=1e-9)
            assert d[q]["ci95"] == pytest.approx(ci, rel=1e-9)
        cells = [read_cells(out / "runs" / n / "run.h5")[k] for n in names]
        mean, _, ci = _ci([st.c_mean for st in cells])
        assert d["c_mean"]["mean"] == pytest.approx(mean, rel=1e-12)
        assert d["c_mean"]["ci95"] == pytest.approx(ci, rel=1e-9)
        assert d["aspect_ratio_mean"]["mean"] == pytest.approx(
            np.mean([st.aspect_ratio_mean for st in cells]), rel=1e-12)
        assert d["triangle_fraction"]["mean"] == pytest.approx(
            np.mean([np.mean(st.order == 3) for st in cells]), rel=1e-12)
    diffs = [d for d in lines if "difference" in d]
    assert [d["difference"] for d in diffs] == [["friction=10", "friction=0.5"]] * 2
    for d in diffs:
        k = d["load_step"]
        a = [_table(ref / n)["z"][k] for n in RUNS if n.startswith("friction=0.5_")]
        b = [_table(ref / n)["z"][k] for n in RUNS if n.startswith("friction=10_")]
        welch = sps.ttest_ind(b, a, equal_var=False)
        lo, hi = welch.confidence_interval(0.95)
        assert d["z"]["diff"] == pytest.approx(np.mean(b) - np.mean(a), rel=1e-12, abs=1e-15)
        if math.isfinite(lo):
            assert d["z"]["ci95"] == pytest.approx((hi - lo) / 2, rel=1e-9)
            assert d["z"]["flagged"] == bool(welch.pvalue < 0.05)
    md = [subprocess.run(CLI + ["ensemble", str(out), "--markdown"], capture_output=True,
                         text=True, timeout=TIMEOUT).stdout for _ in range(2)]
    assert md[0] == md[1] and md[0].startswith(
        "### friction=0.5, void ratio and coordination (Figs. 2-4): mean ± 95 % CI over 2 runs")
    assert "| step | P* |" in md[0] and "### friction=10 − friction=0.5, cell order" in md[0]
    # the ensemble reads only the two small files: the same tables without the run folders
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("manifest.json", "sweep.csv"):
        shutil.copy(out / name, bare / name)
    res = subprocess.run(CLI + ["ensemble", str(bare), "--markdown"], capture_output=True,
                         text=True, timeout=TIMEOUT)
    assert res.returncode == 0 and res.stdout == md[0], res.stderr[-3000:]
    report = tmp_path / "ensemble.html"
    res = subprocess.run(CLI + ["ensemble", str(out), "--out", str(report)], capture_output=True,
                         text=True, timeout=TIMEOUT)
    assert res.returncode == 0, res.stderr[-3000:]
    html = report.read_text()
    for fig in ("Fig. 2", "Fig. 4", "Fig. 5", "Fig. 12"):
        assert f"<figcaption>{fig}</figcaption>" in html
    assert html.count("data:image/png;base64,") == 4


def _wait_file(path: Path, proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.stderr.read()[-3000:]
        assert time.monotonic() < deadline, f"{path} did not appear"
        time.sleep(0.1)


def test_external_scheduler_and_worker(swept, tmp_path):
    from distributed import Client

    sched_file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    procs = [subprocess.Popen(dask + ["scheduler", "--host", "127.0.0.1", "--port", "0",
                                      "--no-dashboard", "--scheduler-file", str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)]
    try:
        _wait_file(sched_file, procs[0])
        procs.append(subprocess.Popen(dask + ["worker", "--scheduler-file", str(sched_file),
                                              "--nthreads", "1", "--nworkers", "1", "--host",
                                              "127.0.0.1", "--no-dashboard"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
        address = json.loads(sched_file.read_text())["address"]
        with Client(address, timeout="60s") as client:
            client.wait_for_workers(1, timeout=120)
        root = swept["root"]
        (tmp_path / "one.toml").write_text(f'base = "{root / "base.toml"}"\n[grid]\n'
                                           '"system.seed" = [1]\n[set]\n"physics.friction" = 0.5\n')
        out = tmp_path / "out"
        res = subprocess.run(CLI + ["sweep", str(tmp_path / "one.toml"), "--out", str(out),
                                    "--scheduler", address], capture_output=True, text=True,
                             timeout=TIMEOUT)
        assert res.returncode == 0, res.stderr[-3000:]
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["runs"][0]["status"] == "done"
        assert manifest["invocations"][-1]["executor"].startswith(f"scheduler {address}, 1 workers")
        got, want = _table(out / "runs" / "seed=1"), _table(swept["ref"] / "friction=0.5_seed=1")
        for col in want:
            if col != "wall_s":
                assert np.array_equal(got[col], want[col], equal_nan=True), col
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=30)
