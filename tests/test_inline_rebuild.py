"""The serial kernel's inline rebuilds (engine/simulation.py ``_advance_serial``,
engine/neighbor.py ``rebuild_fused``): a rebuild inside a chunk is done in the kernel, between two
steps, instead of at the start of the next chunk from Python. It must change nothing: a loose
gas compressed by the servo (a rebuild every few tens of steps, the pair buffer growing as the
box shrinks, discs sorted every few rebuilds) gives bitwise the same trajectory, tangential
history, stress and rebuild count with chunks of 150 steps (inline rebuilds, one overflowing) as
with chunks of one step (every rebuild from Python, the multi-kernel build). The persistent
kernel's inline rebuilds (on its team, ``rebuild_team``; a team of one here) are held to the same
reference."""

import math

import numpy as np
import pytest

from taichi_dem import config
from taichi_dem.engine.controller import rate_cap
from taichi_dem.engine.model import build_model
from taichi_dem.engine.simulation import Simulation

N = 150
STEPS = 1500


def loose_gas(seed=5):
    R = config.Config().physics.radius
    rng = np.random.default_rng(seed)
    side = math.sqrt(N * math.pi * R**2 / 0.2)
    k = int(math.ceil(math.sqrt(N)))
    g = (np.stack(np.meshgrid(np.arange(k), np.arange(k)), -1).reshape(-1, 2)[:N] + 0.5) * side / k
    box = np.array([side, side])
    return np.mod(g + rng.normal(0, 0.3 * R, (N, 2)), box), box, rng.normal(0, 5e-4, (N, 2))


def compress(chunk, kernel="serial"):
    cfg = config.Config().replace(numerics={"chunk": chunk, "sort_every": 3, "pair_capacity": 1},
                                  controller={"max_inertial_number": 1e-1},
                                  backend={"kernel": kernel})
    sim = Simulation(cfg, *loose_gas(), warn=lambda *a: None)
    assert sim.kernel == kernel
    calls = []
    python_rebuild = sim._rebuild
    sim._rebuild = lambda *a, **k: (calls.append(1), python_rebuild(*a, **k))[1]
    p_ext = 1.0 * sim.model.pressure_scale
    sim.set_servo(p_ext, rate_cap(p_ext, sim.model.mass, cfg.controller.max_inertial_number))
    capacity = sim.nl.pb.capacity
    sim.overflowed_inline = 0
    finish = sim.nl.finish_overflowed

    def counted(*a):
        sim.overflowed_inline += 1
        finish(*a)
    sim.nl.finish_overflowed = counted
    done = sim.run(STEPS)
    assert done == STEPS
    return sim, len(calls), capacity


@pytest.fixture(scope="module")
def reference():
    return compress(1)


@pytest.fixture(scope="module", params=["serial", "persistent"])
def both(request, reference):
    return compress(150, request.param), reference


def test_inline_rebuilds_happen_and_grow_the_buffer(both):
    (sim, python_calls, capacity), _ = both
    assert sim.nl.rebuilds >= 20  # the gas needs many rebuilds
    assert python_calls < sim.nl.rebuilds / 2  # most of them inside the kernel
    assert sim.nl.pb.capacity > capacity and sim.nl.grows >= 1  # and the buffer grew


def test_inline_rebuilds_change_no_bit(both):
    (a, _, _), (b, calls_b, _) = both
    assert calls_b == b.nl.rebuilds - 1  # one step a chunk: all from Python (but set_state's)
    assert a.nl.rebuilds == b.nl.rebuilds and a.nl.grows == b.nl.grows
    sa, sb = a.state(), b.state()
    for name in ("position", "velocity", "angular_velocity", "box", "history_pairs",
                 "history_displacement"):
        assert np.array_equal(getattr(sa, name), getattr(sb, name)), name
    assert np.array_equal(a.stress_tensor(), b.stress_tensor())
    assert a.step == b.step == STEPS


def test_an_inline_rebuild_overflowed(both):
    (sim, _, _), _ = both
    assert sim.overflowed_inline >= 1  # the OVERFLOW path of the kernel was taken


@pytest.mark.parametrize("kernel", ["serial", "persistent"])
def test_a_box_shrunk_below_two_list_radii_stops_with_its_name(kernel):
    """The box compressed below 2 r_list inside a chunk: the inline rebuild refuses it (BAD_BOX)
    and the run stops naming the box, from the next chunk's rebuild."""
    cfg = config.Config().replace(system={"n": 2}, numerics={"chunk": 50},
                                  backend={"kernel": kernel})
    r_list = build_model(cfg, warn=lambda *a: None).r_list  # cut-off plus skin, m
    sim = Simulation(cfg, np.array([[0.25, 0.5], [0.75, 0.5]]) * 2.3 * r_list,
                     np.array([2.3, 2.3]) * r_list, warn=lambda *a: None)
    assert sim.kernel == kernel
    sim.set_rate(np.array([-2e-3, -2e-3]) / sim.dt)
    with pytest.raises(ValueError, match=r"smaller than 2 r_list = 3\.2e-08 m"):
        sim.run(2000)
    assert 50 < sim.step < 100  # inside the second chunk
