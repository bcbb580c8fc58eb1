"""``taichi-dem run CONFIG --resume`` with a CONFIG that differs from the run's own (issue 11):
refused with the differing keys, except the safe sections and an extended load program, which
continues a finished run (here: unloading after the last step) and leaves its first load steps
unchanged bitwise; the run file records the new config and keeps the old one."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from taichi_dem import cli
from taichi_dem import config as config_mod
from taichi_dem.config import Config, ConfigError
from taichi_dem.protocol.resume import resume_config
from taichi_dem.storage.reader import RunReader

CLI = [sys.executable, "-m", "taichi_dem.cli"]
ONE_STEP = """
[system]
n = 100
packing_fraction = 0.45
seed = 3
[loading]
P_star = [1.0]
window = 500
max_steps = 200000
[output]
snapshot_every = 2000
frame_every = 0
render = false
"""


def test_resume_config_rules():
    run = Config().replace(loading={"P_star": [0.5, 1.0]})
    # safe sections and an extension of the program in effect
    same = run.replace(output={"snapshot_every": 7, "render": False}, backend={"threads": 2})
    assert resume_config(run, same, "r.h5") is same
    longer = run.replace(loading={"P_star": [0.5, 1.0, 0.25]})
    assert resume_config(run, longer, "r.h5") is longer
    cases = {
        "physics.friction = 10.0 (the run has 0.5)": run.replace(physics={"friction": 10.0}),
        "loading.P_star = [0.5] (the run has [0.5, 1.0])": run.replace(loading={"P_star": [0.5]}),
        "loading.P_star = [0.5, 2.0, 3.0]": run.replace(loading={"P_star": [0.5, 2.0, 3.0]}),
        # the key not in effect may not change: a pressure list would replace the P_star program
        "loading.pressure = [0.001]": run.replace(loading={"pressure": [1e-3]}),
    }
    for needle, cfg in cases.items():
        with pytest.raises(ConfigError) as err:
            resume_config(run, cfg, "r.h5")
        assert needle in str(err.value) and "cannot resume r.h5" in str(err.value)
    two = run.replace(physics={"friction": 10.0}, system={"seed": 9}, output={"frame_size": 64})
    with pytest.raises(ConfigError) as err:
        resume_config(run, two, "r.h5")
    msg = str(err.value)
    assert "physics.friction" in msg and "system.seed = 9" in msg and "frame_size" not in msg
    by_pressure = Config().replace(physics={"dlvo": False}, loading={"pressure": [1e-3]})
    assert resume_config(by_pressure, by_pressure.replace(loading={"pressure": [1e-3, 5e-4]}), "r")


def _run(cfg_path: Path, out: Path, *extra) -> subprocess.Popen:
    return subprocess.Popen(CLI + ["run", str(cfg_path), "--out", str(out), "--quiet", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen) -> None:
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]


def _refused(argv, capsys, monkeypatch) -> str:
    from taichi_dem.engine import simulation

    def boom(*a, **k):
        raise AssertionError("a Simulation was built before the error")

    with monkeypatch.context() as m:
        m.setattr(simulation.Simulation, "__init__", boom)
        assert cli.main(argv) == 2
    return capsys.readouterr().err


def test_changed_config_refused_extended_program_continues(tmp_path, capsys, monkeypatch):
    one = tmp_path / "one.toml"
    one.write_text(ONE_STEP)
    two = tmp_path / "two.toml"  # the same run, unloaded to half the pressure after its last step
    two.write_text(ONE_STEP.replace("P_star = [1.0]", "P_star = [1.0, 0.5]"))
    run, ref = tmp_path / "run", tmp_path / "ref"
    jobs = [_run(one, run), _run(two, ref)]  # ref: the two-step program without a stop
    for j in jobs:
        _finish(j)
    with RunReader(run / "run.h5") as r:
        before = r.load_steps()
        n_snap = r.n_snapshots
    data = (run / "run.h5").read_bytes()

    # a changed physics key: refused with the key and both values, before any compute
    bad = tmp_path / "bad.toml"
    bad.write_text(ONE_STEP.replace("seed = 3", "seed = 3\n[physics]\nfriction = 10.0"))
    err = _refused(["run", str(bad), "--out", str(run), "--resume", "--quiet"], capsys, monkeypatch)
    assert "physics.friction = 10.0 (the run has 0.5)" in err and err.count("\n") == 1
    bad.write_text(ONE_STEP.replace("P_star = [1.0]", "P_star = [2.0, 0.5]"))
    err = _refused(["run", str(bad), "--out", str(run), "--resume", "--quiet"], capsys, monkeypatch)
    assert "loading.P_star = [2.0, 0.5] (the run has [1.0])" in err
    assert (run / "run.h5").read_bytes() == data  # untouched

    # the extended program (and a safe key: frame_size) continues the finished run
    two_safe = tmp_path / "two_safe.toml"
    two_safe.write_text(two.read_text().replace("frame_every = 0", "frame_every = 0\nframe_size = 64"))
    _finish(_run(two_safe, run, "--resume"))
    with RunReader(run / "run.h5") as r, RunReader(ref / "run.h5") as q:
        after, expect = r.load_steps(), q.load_steps()
        assert config_mod.from_dict(r.config) == config_mod.load(two_safe)
        assert r.config_toml == two_safe.read_text()
        (old,) = r.config_history
        assert old["load_steps"] == 1 and old["snapshots"] == n_snap
        assert config_mod.from_dict(old["config"]) == config_mod.load(one)
        assert old["config_toml"] == ONE_STEP
        for j in range(n_snap):  # the snapshots of the first load step are unchanged
            a, b = r.snapshot(j), q.snapshot(j)
            assert np.array_equal(a.state.position, b.state.position) and a.step == b.step
    for col in before:  # the first load step is unchanged, every column, wall time included
        assert np.array_equal(after[col][:1], before[col], equal_nan=True), col
    assert len(after["index"]) == 2 and after["P_star"][1] == 0.5
    for col in expect:  # the continuation is the uninterrupted two-step run, bitwise
        if col != "wall_s":
            assert np.array_equal(after[col], expect[col], equal_nan=True), col
    assert "resumed from snapshot" in (run / "log.txt").read_text()

    # summary says so; a resume with the same config adds nothing
    assert cli.main(["summary", str(run / "run.h5")]) == 0
    assert "resumed with a new config after 1 load steps" in capsys.readouterr().out
    _finish(_run(two_safe, run, "--resume"))
    with RunReader(run / "run.h5") as r:
        assert len(r.load_steps()["index"]) == 2 and len(r.config_history) == 1
