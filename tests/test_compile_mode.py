"""The fast compile mode (``TAICHI_DEM_COMPILE=fast``, engine/backend.py) that the test suite
runs in gives bitwise the results of the default (optimized) kernels. The three step kernels in
double precision are compared across the modes by tests/test_determinism.py (its two-thread
process runs optimized, against this suite's fast one-thread serial kernel); here single
precision with the non-default force options, on a dense packing under the stress servo with
neighbour-list rebuilds, each mode in its own process. And an unknown mode is refused."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from taichi_dem.engine import backend

_SCRIPT = r"""
import hashlib, json
from taichi_dem.engine import backend
from taichi_dem.engine.simulation import Simulation
from taichi_dem.tools.scenes import bench_config, dense_scene, start_servo

N, STEPS = 300, 1500
CASES = [(1, "serial", "f32", {"friction_bound": "net", "min_separation_rule": "cap"})]
rows = []
for threads, kernel, precision, physics in CASES:
    cfg = bench_config(N, "cpu", threads, kernel).replace(numerics={"precision": precision},
                                                          physics=physics)
    backend.init("cpu", threads, precision)
    position, box = dense_scene(N, cfg.physics.radius)
    sim = Simulation(cfg, position, box, warn=lambda *a: None)
    start_servo(sim, cfg, "dense")
    sim.run(STEPS)
    st = sim.state()
    digest = hashlib.sha256()
    for a in (st.position, st.velocity, st.angular_velocity, st.box, st.history_pairs,
              st.history_displacement):
        digest.update(a.tobytes())
    rows.append([kernel, threads, precision, sim.kernel, sim.nl.rebuilds, digest.hexdigest()])
print(json.dumps([backend.compile_mode(), rows]))
"""


def _run(mode: str):
    env = dict(os.environ, TAICHI_DEM_COMPILE=mode)
    res = subprocess.run([sys.executable, "-c", _SCRIPT], capture_output=True, text=True,
                         timeout=900, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_fast_compile_mode_gives_the_optimized_bits():
    (m_opt, optimized), (m_fast, fast) = _run("optimized"), _run("fast")
    assert (m_opt, m_fast) == ("optimized", "fast")
    assert len(optimized) == 1
    for row in optimized:
        assert row[3] == "serial" and row[4] > 0, row  # the servo compacts: the list was rebuilt
    assert fast == optimized


def test_unknown_compile_mode_is_refused(monkeypatch):
    before = backend.current()
    monkeypatch.setenv("TAICHI_DEM_COMPILE", "turbo")
    with pytest.raises(ValueError, match=r"TAICHI_DEM_COMPILE = 'turbo': allowed \['fast', "
                                         r"'optimized'\]"):
        backend.init("cpu", 1, "f64")
    assert backend.current() == before  # the live runtime is kept
