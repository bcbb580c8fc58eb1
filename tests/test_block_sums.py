"""``backend.sums = "blocks"``: the parallel kernel's measurement (stress, kinetic energies,
overlap guard, free spinners) in SUM_BLOCKS slices summed in parallel, then in slice order, and
its neighbour list's counting sorts and prefix sums in parallel blocks, the GPU's default
(engine/simulation.py, engine/neighbor.py). Here on the CPU: the same values as the serial sums
to rounding on a dense packing whose slices hold many pairs, the same bits on one and two
threads, the same list as the serial loops build, the overlap guard's stop and message, and the
choices ``auto`` makes and refuses."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from taichi_dem import config
from taichi_dem.engine.simulation import SUM_BLOCKS, Simulation, SimulationError, fresh_state
from taichi_dem.tools.scenes import bench_config, dense_scene, start_servo

N = 4000  # ~10,000 listed pairs: ~10 a slice
R = config.Config().physics.radius


def _dense(threads: int = 1, bound: str = "net", warn=None):
    cfg = bench_config(N, "cpu", threads, "parallel").replace(
        backend={"sums": "blocks"}, physics={"friction_bound": bound})
    pos, box = dense_scene(N, cfg.physics.radius, seed=4)
    sim = Simulation(cfg, pos, box, warn=warn or (lambda *a: None))
    start_servo(sim, cfg)
    return sim


def _list_checks(sim) -> dict[str, bool]:
    """The neighbour list against what its counting sorts must give (numpy): each cell's discs
    and each disc's j-list pairs in increasing order, the CSR and j-list starts the counts'
    prefix sums, the pairs grouped by their first disc."""
    a = sim.nl.arrays()
    n = len(a["cell_of"])
    return {"cells": np.array_equal(a["cell_items"], np.argsort(a["cell_of"], kind="stable")),
            "csr": np.array_equal(a["pair_start"],
                                  np.concatenate([[0], np.cumsum(np.bincount(a["pair_i"], minlength=n))])),
            "grouped": bool(np.all(np.diff(a["pair_i"]) >= 0)),
            "jlist": np.array_equal(a["jlist"], np.argsort(a["pair_j"], kind="stable")),
            "jstart": np.array_equal(a["jstart"],
                                     np.concatenate([[0], np.cumsum(np.bincount(a["pair_j"], minlength=n))])),
            "pairs": len(a["pair_j"]) >= N}


def _measured(sim) -> tuple[np.ndarray, float, float]:
    return sim._stress.to_numpy().copy(), float(sim._kinetic_test[None]), float(sim._kinetic[None])


def test_block_sums_equal_the_serial_sums_to_rounding():
    sim = _dense()  # the net friction bound: free spinners left out of the test's energy
    assert sim.sums == "blocks" and sim.kernel == "parallel" and sim.model.free_spin
    assert sim.nl.blocks  # the list build in blocks too
    sim.run(200)  # 20 measurements, the last at step 200
    assert sim.step == 200 and int(sim._part_step[None]) == 200
    assert sim.nl.npairs[None] >= 8 * SUM_BLOCKS  # slices of many pairs, not of one
    stress, ke_test, ke = _measured(sim)
    sim._measure_kernel(sim.nl.pb)  # the serial sums of the same state
    s_stress, s_ke_test, s_ke = _measured(sim)
    assert np.max(np.abs(stress - s_stress)) <= 1e-13 * np.max(np.abs(s_stress))
    assert ke_test == pytest.approx(s_ke_test, rel=1e-13) and ke == pytest.approx(s_ke, rel=1e-13)
    assert ke_test < ke  # some spin left out, as in the serial sums
    assert np.all(np.isfinite(stress)) and np.any(stress != 0)


_BITS = r"""
import json, sys
sys.path.insert(0, "tests")
from taichi_dem.engine import backend
import test_block_sums as t
threads = int(sys.argv[1])
backend.init("cpu", threads, "f64")
sim = t._dense(threads)
built = t._list_checks(sim)  # the list the Simulation built from the scene
sim.run(300)
st = sim.state()
stress, ke_test, ke = t._measured(sim)
print(json.dumps({"x": st.position.tobytes().hex(), "v": st.velocity.tobytes().hex(),
                  "w": st.angular_velocity.tobytes().hex(), "box": st.box.tobytes().hex(),
                  "stress": stress.tobytes().hex(), "ke": [ke_test, ke], "step": sim.step,
                  "list": built}))
"""


def test_block_sums_are_the_same_bits_on_one_and_two_threads():
    out = []
    for threads in (1, 2):
        res = subprocess.run([sys.executable, "-c", _BITS, str(threads)], capture_output=True,
                             text=True, timeout=600)
        assert res.returncode == 0, res.stderr[-3000:]
        out.append(json.loads(res.stdout.splitlines()[-1]))
    assert out[0]["step"] == 300 and out[0] == out[1]
    # the block mode's list (atomic counts, block prefix sums, sorted scatters; two threads
    # racing in the second process) is what the one-thread counting sorts give
    assert out[1]["list"] == {k: True for k in out[1]["list"]}, out[1]["list"]


def test_overlap_guard_stops_the_run_from_the_block_sums():
    """The head-on collision of tests/test_engine.py (max_overlap 0.2 R, 1e-3 m/s reaches
    ~0.3 R) with the parallel kernel's block sums: the same stop, its pair and value."""
    cfg = config.Config().replace(physics={"dlvo": False, "tangential": False},
                                  numerics={"max_overlap": 0.2},
                                  backend={"kernel": "parallel", "sums": "blocks"})
    big = np.array([40 * R, 40 * R])
    x = np.array([[5 * R, 20 * R], [15 * R, 20 * R]])
    v = np.array([[1e-3, 0.0], [-1e-3, 0.0]])
    sim = Simulation(cfg, x, big, v, warn=lambda *a: None)
    assert sim.sums == "blocks"
    with pytest.raises(SimulationError) as exc:
        sim.run(2000)
    msg = str(exc.value)
    assert "an overlap exceeded numerics.max_overlap" in msg and "disc/pair 0;" in msg
    overlap = float(msg.split("(value ")[1].split(",")[0])
    assert 0.2 < overlap < 0.35  # (2R - r) / R of the pair when the guard fired


def test_auto_is_serial_on_the_cpu_and_blocks_is_refused_where_it_cannot_apply():
    base = bench_config(100, "cpu", 1, "parallel")
    x, box = dense_scene(100, R, seed=1)
    assert Simulation(base, x, box, warn=lambda *a: None).sums == "serial"  # auto on the CPU
    with pytest.raises(config.ConfigError, match=r"sums = 'blocks' with kernel = 'serial'"):
        base.replace(backend={"kernel": "serial", "sums": "blocks"})
    warned = []
    sim = Simulation(base.replace(backend={"kernel": "auto", "sums": "blocks"}), x, box,
                     warn=warned.append)  # auto on one CPU thread: the serial kernel
    assert sim.kernel == "serial" and sim.sums == "serial"
    assert any("backend.sums = 'blocks' is for the parallel kernel" in w for w in warned)
    sim.set_state(fresh_state(x, box))
    assert sim.run(20) == 20
