"""Determinism on the CPU backend: same config + state -> bitwise identical trajectories, for
repeated runs, for a fresh Simulation, and for 1 thread (serial multi-step kernel) vs 2 threads
(one parallel kernel per step). The 2-thread run is a subprocess, so this process keeps the
session's 1-thread Taichi runtime."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from taichi_dem import config
from taichi_dem.engine.simulation import Simulation, fresh_state

N = 40
STEPS = 600
CFG = config.Config().replace(numerics={"chunk": 150, "sort_every": 2})


def initial_state():
    rng = np.random.default_rng(99)
    R = CFG.physics.radius
    side = math.sqrt(N * math.pi * R**2 / 0.5)
    box = np.array([side, side])
    # a jittered square lattice: dense, many contacts, no big overlaps
    k = int(math.ceil(math.sqrt(N)))
    g = (np.stack(np.meshgrid(np.arange(k), np.arange(k)), -1).reshape(-1, 2)[:N] + 0.5) * side / k
    x = np.mod(g + rng.normal(0, 0.1 * R, (N, 2)), box)
    v = rng.normal(0, 3e-4, (N, 2))
    w = rng.normal(0, 1e4, N)
    return x, box, v, w


def trajectory(threads=None):
    cfg = CFG if threads is None else CFG.replace(backend={"threads": threads, "kernel": "parallel"})
    x, box, v, w = initial_state()
    sim = Simulation(cfg, x, box, v, w, warn=lambda *a: None)
    sim.set_servo(None)
    sim.run(STEPS)
    st = sim.state()
    return sim, st


_SCRIPT = r"""
import sys, json, numpy as np
sys.path.insert(0, sys.argv[2])
from taichi_dem.engine import backend
threads = int(sys.argv[1])
backend.init("cpu", threads, "f64")
import test_determinism as td
sim, st = td.trajectory(threads)
np.savez(sys.argv[3], position=st.position, velocity=st.velocity,
         w=st.angular_velocity, box=st.box, rebuilds=sim.nl.rebuilds,
         serial=sim.serial)
"""


def run_subprocess(threads, tmp_path):
    out = tmp_path / f"t{threads}.npz"
    here = os.path.dirname(os.path.abspath(__file__))
    res = subprocess.run([sys.executable, "-c", _SCRIPT, str(threads), here, str(out)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    return np.load(out)


@pytest.fixture(scope="module")
def reference():
    return trajectory()


def test_same_state_same_result(reference):
    sim, st = reference
    assert sim.nl.rebuilds > 3 and len(sim.contacts().pairs) > 10  # sorting and contacts exercised
    # the same Simulation, reset to the same initial state
    x, box, v, w = initial_state()
    sim.set_state(fresh_state(x, box, v, w))
    sim.run(STEPS)
    again = sim.state()
    for key in ("position", "velocity", "angular_velocity", "box"):
        assert np.array_equal(getattr(again, key), getattr(st, key)), key
    # run in different call sizes: same bits
    sim.set_state(fresh_state(x, box, v, w))
    done = 0
    for k in (1, 7, 150, 300, 142):
        done += sim.run(k)
    assert done == STEPS
    np.testing.assert_array_equal(sim.state().position, st.position)


def test_fresh_simulation_same_result(reference):
    _, st = reference
    _, st2 = trajectory()
    np.testing.assert_array_equal(st2.position, st.position)
    np.testing.assert_array_equal(st2.velocity, st.velocity)


def test_serial_vs_parallel_kernels_bitwise(reference, tmp_path):
    _, st = reference
    par = run_subprocess(2, tmp_path)
    assert not par["serial"] and reference[0].serial  # the two kernels were compared
    assert np.array_equal(par["position"], st.position)
    assert np.array_equal(par["velocity"], st.velocity)
    assert np.array_equal(par["w"], st.angular_velocity)
    assert np.array_equal(par["box"], st.box)
