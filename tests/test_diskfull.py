"""A full disk (issue 11): a run whose folder is a 2 MB tmpfs stops with exit code 4 and one
clear line (what failed, the last complete snapshot, that --resume continues), no traceback and
no segmentation fault; its run file stays readable; the sweep marks it failed-resumable and goes
on with the other run; once there is room the same sweep resumes it from that snapshot.

Needs to mount a tmpfs (root, or a user namespace that allows it): skipped where it cannot.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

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
snapshot_every = 250
frame_every = 0
render = false
"""
# seed 1 writes ~200 snapshots of ~32 kB into a 2 MB file system; seed 2 only its load step
SWEEP = """
base = "base.toml"
[grid]
"system.seed" = [1, 2]
[[where]]
match = { "system.seed" = 2 }
set = { "loading.P_star" = [1.0], "output.snapshot_every" = 0 }
"""


def _mount(path: Path, size: str, remount: bool = False) -> subprocess.CompletedProcess:
    opts = f"remount,size={size}" if remount else f"size={size}"
    return subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)],
                          capture_output=True, text=True)


def test_full_disk_fails_resumable_and_resumes(tmp_path):
    (tmp_path / "base.toml").write_text(BASE)
    (tmp_path / "sweep.toml").write_text(SWEEP)
    out = tmp_path / "out"
    small = out / "runs" / "seed=1"
    small.mkdir(parents=True)
    res = _mount(small, "2m")
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.strip()}")
    try:
        sweep = CLI + ["sweep", str(tmp_path / "sweep.toml"), "--out", str(out), "--workers", "1"]
        res = subprocess.run(sweep, capture_output=True, text=True, timeout=900)
        assert res.returncode == 1, res.stderr[-3000:]
        runs = {r["name"]: r for r in json.loads((out / "manifest.json").read_text())["runs"]}
        assert runs["seed=2"]["status"] == "done"  # the sweep went on with the other run
        full = runs["seed=1"]
        assert (full["status"], full["rc"], full["attempts"]) == ("failed-resumable", 4, 1)
        msg = full["message"]
        assert msg.startswith("taichi-dem run: error: writing run file ") and msg.count("\n") == 0
        assert "failed: No space left on device" in msg and "--resume` continues" in msg
        log = (small / "sweep.log").read_text()
        assert "Traceback" not in log and "egmentation" not in log
        assert [ln for ln in log.splitlines() if ln.startswith("taichi-dem")] == [msg]
        m = re.search(r"keeps (\d+) complete snapshots, the last at step (\d+) \((\w+), load step", msg)
        n_snap, step = int(m.group(1)), int(m.group(2))
        with RunReader(small / "run.h5") as r:  # consistent: every frame it counts is complete
            assert r.n_snapshots == n_snap and r.snapshot(-1).step == step
            assert r.n_load_steps < 2
        # room again: the same sweep resumes the run from that snapshot and finishes it
        assert _mount(small, "64m", remount=True).returncode == 0
        res = subprocess.run(sweep, capture_output=True, text=True, timeout=900)
        assert res.returncode == 0, res.stderr[-3000:]
        runs = {r["name"]: r for r in json.loads((out / "manifest.json").read_text())["runs"]}
        assert runs["seed=1"]["status"] == "done" and runs["seed=1"]["attempts"] == 2
        assert f"resumed from snapshot at step {step} " in (small / "log.txt").read_text()
        with RunReader(small / "run.h5") as r:
            table = r.load_steps()
            assert list(table["equilibrated"]) == [1, 1]
    finally:
        subprocess.run(["umount", str(small)], capture_output=True)
