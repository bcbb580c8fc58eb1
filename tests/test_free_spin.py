"""Free spinners under the net friction bound (engine/controller.py): a disc none of whose
touching pairs is in net compression takes no torque, keeps its spin exactly, and the equilibrium
test leaves that spin out; under the contact bound every spin counts."""

import numpy as np
import pytest

from taichi_dem import config
from taichi_dem.engine.controller import criterion_kinetic_energy_np, free_spinners_np
from taichi_dem.engine.simulation import Simulation, fresh_state

BASE = config.Config()
R = BASE.physics.radius
BOX = np.array([20 * R, 20 * R])


def _scene(sim):
    """Pair 0-1 in net tension (overlap delta0 / 2: the spring holds half the DLVO pull), pair
    2-3 in net compression (overlap 2 delta0), disc 4 alone; every disc spins, 4 also moves."""
    d0 = sim.model.delta0
    x = np.array([[5 * R, 10 * R], [7 * R - 0.5 * d0, 10 * R], [5 * R, 15 * R],
                  [7 * R - 2 * d0, 15 * R], [15 * R, 4 * R]])
    v = np.zeros((5, 2))
    v[4] = [3e-4, -1e-4]
    w = np.array([2e3, -1e3, 5e2, 1.5e3, -4e3])
    sim.set_state(fresh_state(x, BOX, v, w))
    return v, w


@pytest.mark.parametrize("bound", ["net", "contact"])
def test_criterion_energy_leaves_out_free_spins_only_under_the_net_bound(bound):
    sim = Simulation(BASE.replace(physics={"friction_bound": bound}), np.full((5, 2), 0.5 * R) +
                     np.arange(5)[:, None] * 3 * R, BOX, warn=lambda *a: None)
    md = sim.model
    assert md.free_spin == (bound == "net")
    v, w = _scene(sim)
    c = sim.contacts()
    assert [tuple(p) for p in c.pairs] == [(0, 1), (2, 3)]
    assert c.normal_force[0] < -0.3 * md.pull_off and c.normal_force[1] > 0.8 * md.pull_off
    free = free_spinners_np(5, c, bound)
    assert free.tolist() == ([True, True, False, False, True] if bound == "net" else [False] * 5)
    total = 0.5 * md.mass * np.sum(v * v) + 0.5 * md.inertia * np.sum(w * w)
    assert sim.kinetic_energy() == pytest.approx(total, rel=1e-12)
    want = criterion_kinetic_energy_np(md.mass, md.inertia, v, w, free)
    assert sim.criterion_kinetic_energy() == pytest.approx(want, rel=1e-12)
    if bound == "net":  # only the compressed pair's spins and disc 4's translation are left
        assert want == pytest.approx(0.5 * md.mass * np.sum(v * v) +
                                     0.5 * md.inertia * (w[2] ** 2 + w[3] ** 2), rel=1e-12)
    else:
        assert want == pytest.approx(total, rel=1e-12)
    # the spins of the tension pair: kept bitwise under "net" (no tangential force, no torque),
    # changed by friction under "contact"; the compressed pair's change under both
    sim.run(3)
    w3 = sim.state(False).angular_velocity
    if bound == "net":
        assert w3[0] == w[0] and w3[1] == w[1] and w3[4] == w[4]
    else:
        assert w3[0] != w[0] and w3[1] != w[1] and w3[4] == w[4]
    assert w3[2] != w[2] and w3[3] != w[3]
