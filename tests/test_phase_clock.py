"""The phase clock of the persistent kernel (engine/phase_clock.py, ``bench --what phases``):
refused where it would be unsafe, and in an uncached runtime (a subprocess, so this process keeps
the suite's runtime) its stamps add up and leave the trajectory bitwise as it is without them."""

import json
import os
import subprocess
import sys

import pytest

from taichi_dem import config
from taichi_dem.engine.phase_clock import PhaseClock

CHILD = r"""
import json, sys
import numpy as np
from taichi_dem.engine import backend
from taichi_dem.engine.phase_clock import PHASES, PhaseClock
from taichi_dem.engine.simulation import Simulation
from taichi_dem.tools.bench import bench_phases
from taichi_dem.tools.scenes import bench_config, relaxed_scene, start_servo

threads, steps = int(sys.argv[1]), int(sys.argv[2])
state = relaxed_scene(200, 300, "cpu", threads=threads).state()
rows = bench_phases(state, (threads,), steps, balances=("adaptive", "equal"))
cfg = bench_config(200, "cpu", threads, "persistent")
backend.init("cpu", threads, "f64", offline_cache=False)
out = {"rows": rows}
for clocked in (False, True):
    clock = PhaseClock(threads, cfg.numerics.chunk) if clocked else None
    sim = Simulation(cfg, state.position, state.box, warn=lambda *a: None, phase_clock=clock)
    sim.set_state(state)
    start_servo(sim, cfg, "dense")
    sim.run(steps)
    s = sim.state()
    out[str(clocked)] = [sim.kernel, s.position.tobytes().hex(), s.velocity.tobytes().hex(),
                         float(sim.pressure()), sim.step]
    if clocked:
        out["counted"] = clock.counted
try:
    Simulation(bench_config(200, "cpu", threads, "serial"), state.position, state.box,
               phase_clock=PhaseClock(threads, 200))
except ValueError as exc:
    out["serial_refused"] = str(exc)
print("RESULT " + json.dumps(out))
"""


def test_refused_in_a_cached_runtime():
    # the suite's runtime (tests/conftest.py) has Taichi's offline cache on
    with pytest.raises(ValueError, match="offline_cache=False"):
        PhaseClock(1, config.Config().numerics.chunk)


@pytest.mark.parametrize("threads", [1, 2])
def test_stamps_add_up_and_change_no_bit(threads):
    steps = 300
    env = dict(os.environ, TAICHI_DEM_COMPILE="fast")
    res = subprocess.run([sys.executable, "-c", CHILD, str(threads), str(steps)],
                         capture_output=True, text=True, timeout=900, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(next(line for line in res.stdout.splitlines() if line.startswith("RESULT "))[7:])
    assert out["False"][0] == out["True"][0] == "persistent"
    assert out["True"] == out["False"]  # same kernel, positions, velocities, pressure, step
    assert out["counted"] == steps  # every step of every kernel call collected
    assert "times the persistent kernel (this Simulation runs the serial kernel)" in out["serial_refused"]
    rows = out["rows"]
    # the two splits took turns in one runtime: a row per (balance, member)
    assert [(r["balance"], r["member"]) for r in rows] == [
        (b, m) for b in ("adaptive", "equal") for m in range(threads)]
    for r in rows:
        assert r["steps"] == steps and r["threads"] == threads and r["repeat"] == 3
        phases = [r[k] for k in r if k.endswith("_us")]
        assert len(phases) == 8 and min(phases) >= 0
        assert sum(phases) == pytest.approx(r["us_per_step_team"], rel=1e-9)
        assert r["pairs_us"] > 0 and r["kick_check_us"] > 0 and r["kick_drift_us"] > 0
        assert r["us_per_step_team"] <= r["us_per_step_wall"]  # the team runs inside the wall time
    assert rows[0]["end_of_step_us"] > 0  # member 0 ends the step; the others wait for it
    if threads == 2:
        assert rows[1]["end_of_step_us"] < rows[0]["end_of_step_us"]
        assert rows[1]["wait_4_us"] > 0
        assert rows[2]["split"] == [0.5] * 3  # equal halves
        assert len(rows[0]["split"]) == 3 and all(0 < f < 1 for f in rows[0]["split"])
    else:
        assert all(r["split"] is None for r in rows)  # a team of one has nothing to split


@pytest.mark.parametrize("flags", [["--arch", "cuda"], ["--kernel", "serial"]])
def test_bench_phases_refuses_what_it_cannot_time(flags, capsys):
    from taichi_dem.cli import main

    assert main(["bench", "--what", "phases", "--n", "100", *flags]) == 2  # before any compute
    assert "--what phases times the persistent kernel on the CPU" in capsys.readouterr().err


def test_balance_is_for_the_phase_rows_only(capsys):
    from taichi_dem.cli import main

    assert main(["bench", "--n", "100", "--balance", "both"]) == 2  # before any compute
    assert "--balance both is for --what phases" in capsys.readouterr().err
