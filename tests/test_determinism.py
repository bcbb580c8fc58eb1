"""Determinism on the CPU backend: same config + state -> bitwise identical trajectories, for
repeated runs, for a fresh Simulation, and for every step kernel (serial, parallel, persistent)
on 1 thread (this process) and 2 threads (a subprocess, so this process keeps the session's
1-thread Taichi runtime): a dense packing of 300 discs under the stress servo through three load
steps, comparing the state, the tangential history and the stress tensor after each. The
two-thread process compiles in the default (optimized) mode of real runs, this one in the
suite's fast mode (tests/conftest.py): the kernels are compared bitwise within each mode, and
the two modes with a tolerance (they are not bitwise the same in general: Taichi's fast math lets
LLVM reassociate floating-point operations differently when the control-flow passes change
the code, engine/backend.py)."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from taichi_dem import config
from taichi_dem.engine.controller import rate_cap
from taichi_dem.engine.simulation import Simulation, fresh_state
from taichi_dem.geometry import minimum_image

N = 40
STEPS = 600
CFG = config.Config().replace(numerics={"chunk": 150, "sort_every": 2})

N_LOAD = 300
LOAD_P_STAR = (0.02, 0.08, 0.32)  # three load steps of the servo
LOAD_STEPS = 400  # steps per load step
KERNELS = ("serial", "parallel", "persistent")


def initial_state(n=N, phi=0.5, seed=99):
    rng = np.random.default_rng(seed)
    R = CFG.physics.radius
    side = math.sqrt(n * math.pi * R**2 / phi)
    box = np.array([side, side])
    # a jittered square lattice: dense, many contacts, no big overlaps
    k = int(math.ceil(math.sqrt(n)))
    g = (np.stack(np.meshgrid(np.arange(k), np.arange(k)), -1).reshape(-1, 2)[:n] + 0.5) * side / k
    x = np.mod(g + rng.normal(0, 0.1 * R, (n, 2)), box)
    v = rng.normal(0, 3e-4, (n, 2))
    w = rng.normal(0, 1e4, n)
    return x, box, v, w


def trajectory():
    x, box, v, w = initial_state()
    sim = Simulation(CFG, x, box, v, w, warn=lambda *a: None)
    sim.set_servo(None)
    sim.run(STEPS)
    return sim, sim.state()


def load_steps(threads: int, kernel: str):
    """The servo through LOAD_P_STAR with ``kernel`` on ``threads`` threads: the Simulation and
    one record per load step (state arrays, history, stress tensor, step)."""
    cfg = CFG.replace(backend={"threads": threads, "kernel": kernel})
    x, box, v, w = initial_state(N_LOAD, phi=0.6, seed=7)
    sim = Simulation(cfg, x, box, v, w, warn=lambda *a: None)
    records = []
    for p_star in LOAD_P_STAR:
        p_ext = p_star * sim.model.pressure_scale
        sim.set_servo(p_ext, rate_cap(p_ext, sim.model.mass, cfg.controller.max_inertial_number))
        sim.run(LOAD_STEPS, stop_when_calm=True)
        st = sim.state()
        records.append({"position": st.position, "velocity": st.velocity,
                        "angular_velocity": st.angular_velocity, "box": st.box, "rate": st.rate,
                        "history_pairs": st.history_pairs,
                        "history_displacement": st.history_displacement,
                        "stress": sim.stress_tensor(), "step": np.array(sim.step)})
    return sim, records


_SCRIPT = r"""
import sys, numpy as np
sys.path.insert(0, sys.argv[2])
from taichi_dem.engine import backend
threads = int(sys.argv[1])
backend.init("cpu", threads, "f64")
import os
import test_determinism as td
from taichi_dem.engine import persistent
out = {"mode": np.array(backend.compile_mode())}
for kernel in td.KERNELS:
    sim, records = td.load_steps(threads, kernel)
    out[f"{kernel}/kernel"] = np.array(sim.kernel)
    if kernel == "persistent":  # its team's pool threads, pinned (engine/affinity.py)
        pin = persistent.pinned[persistent.team_key(threads)]
        out["pin/tids"], out["pin/cpus"] = np.array(pin["tids"]), np.array(pin["cpus"])
        out["pin/affinity"] = np.array([sorted(os.sched_getaffinity(t)) for t in pin["tids"]])
        out["pin/allowed"] = np.array(sorted(os.sched_getaffinity(0)))
    for i, rec in enumerate(records):
        for key, value in rec.items():
            out[f"{kernel}/{i}/{key}"] = value
np.savez(sys.argv[3], **out)
"""


def kernels_in_subprocess(threads, tmp_path):
    out = tmp_path / f"t{threads}.npz"
    here = os.path.dirname(os.path.abspath(__file__))
    res = subprocess.run([sys.executable, "-c", _SCRIPT, str(threads), here, str(out)],
                         capture_output=True, text=True, timeout=900,
                         env=dict(os.environ, TAICHI_DEM_COMPILE="optimized"))
    assert res.returncode == 0, res.stderr[-3000:]
    return dict(np.load(out))


@pytest.fixture(scope="module")
def reference():
    return trajectory()


@pytest.fixture(scope="module")
def serial_load_steps():
    sim, records = load_steps(1, "serial")
    assert sim.kernel == "serial"
    return records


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


def assert_same_records(records, reference, what):
    for i, (rec, ref) in enumerate(zip(records, reference, strict=True)):
        for key, value in ref.items():
            assert np.array_equal(rec[key], value), f"{what}, load step {i}: {key} differs"


def test_load_steps_exercise_the_engine(serial_load_steps):
    recs = serial_load_steps
    # the servo moved the box at every load step, contacts with history exist, stress is real
    boxes = [r["box"][0] for r in recs]
    assert boxes[0] != boxes[1] != boxes[2]
    assert all(len(r["history_pairs"]) > 100 for r in recs)
    assert all(np.trace(r["stress"]) != 0 for r in recs)
    steps = [int(r["step"]) for r in recs]
    assert 0 < steps[0] < steps[1] < steps[2] <= 3 * LOAD_STEPS


@pytest.mark.parametrize("kernel", ["parallel", "persistent"])
def test_kernels_bitwise_on_one_thread(serial_load_steps, kernel):
    sim, records = load_steps(1, kernel)
    assert sim.kernel == kernel  # no fallback: the kernel named was the one compared
    assert_same_records(records, serial_load_steps, f"{kernel} kernel, 1 thread")


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs 2 CPUs for a 2-thread team")
def test_kernels_bitwise_on_two_threads(serial_load_steps, tmp_path):
    got = kernels_in_subprocess(2, tmp_path)
    assert str(got["mode"]) == "optimized"
    # the team ran pinned: its two pool threads on one distinct allowed CPU each
    cpus = got["pin/cpus"].tolist()
    assert len(set(got["pin/tids"].tolist())) == 2 and len(set(cpus)) == 2
    assert got["pin/affinity"].tolist() == [[c] for c in cpus]
    assert set(cpus) <= set(got["pin/allowed"].tolist())
    runs = {}
    for kernel in KERNELS:
        assert str(got[f"{kernel}/kernel"]) == kernel  # no fallback
        runs[kernel] = [{key: got[f"{kernel}/{i}/{key}"] for key in serial_load_steps[0]}
                        for i in range(len(LOAD_P_STAR))]
    for kernel in ("parallel", "persistent"):
        assert_same_records(runs[kernel], runs["serial"], f"{kernel} kernel, 2 threads, optimized")
    # the optimized build against this process's fast one: the same physics to rounding
    R = CFG.physics.radius
    for i, (opt, fast) in enumerate(zip(runs["serial"], serial_load_steps, strict=True)):
        assert int(opt["step"]) == int(fast["step"]), i
        np.testing.assert_allclose(opt["box"], fast["box"], rtol=1e-9, err_msg=str(i))
        d = minimum_image(opt["position"] - fast["position"], opt["box"])
        assert np.abs(d).max() < 1e-6 * R, i
        np.testing.assert_allclose(opt["stress"], fast["stress"], rtol=1e-6,
                                   atol=1e-9 * np.abs(fast["stress"]).max(), err_msg=str(i))
