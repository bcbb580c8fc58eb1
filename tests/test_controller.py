"""The stress servo per axis in a box of aspect ratio 2, and the equilibrium detector's box
strain-rate criterion (``loading.rate_tol``) on its own, both against numpy evaluations of the
state after every controller interval. CPU, 1 thread, f64."""

import math

import numpy as np

from taichi_dem import config
from taichi_dem.engine.controller import rate_cap, servo_rate_np
from taichi_dem.engine.simulation import Simulation

# the pressure and kinetic-energy criteria never bind here: the counter follows the rate alone
CFG = config.Config().replace(loading={"pressure_tol": 1.0, "kinetic_tol": 1e6, "rate_tol": 0.02})
R = CFG.physics.radius


def lattice_aspect_two(squeeze=0.97):
    """(position, box): 6 x 14 triangular lattice of spacing a = 0.92 * 2R (overlaps 0.16 R, above
    the adhesive 0.066 R: compressive), box 6 a x 14 a sqrt(3)/2 (Ly / Lx = 2.02), squeezed along
    x by ``squeeze``: sigma_xx > sigma_yy."""
    a = 0.92 * 2 * R
    i, j = np.meshgrid(np.arange(6), np.arange(14), indexing="ij")
    x = np.stack([(i + 0.5 * (j % 2)) * a, j * a * math.sqrt(3) / 2], -1).reshape(-1, 2)
    box = np.array([6 * a, 14 * a * math.sqrt(3) / 2])
    scale = np.array([squeeze, 1.0])
    return np.mod(x * scale + 0.25 * a, box * scale), box * scale


def test_servo_per_axis_and_rate_criterion_alone():
    x, box = lattice_aspect_two()
    sim = Simulation(CFG, x, box, warn=lambda *a: None)
    md = sim.model
    s0 = sim.stress_tensor()
    assert s0[0, 0] > 1.2 * s0[1, 1] > 0  # anisotropic start
    p_ext = 0.5 * (s0[0, 0] + s0[1, 1])
    rm = rate_cap(p_ext, md.mass, CFG.controller.max_inertial_number)
    sim.set_servo(p_ext, rm)
    interval, gain, tol = CFG.controller.interval, CFG.controller.gain, CFG.loading.rate_tol
    calm = 0
    seen = {"split": 0, "calm": 0}
    for _ in range(400):
        sim.run(interval)
        st = sim.state()
        s = sim.stress_tensor()  # the stress the servo measured at this step
        # each axis follows its own stress (controller.py): the two rates differ
        want = servo_rate_np(np.array([s[0, 0], s[1, 1]]), p_ext, gain, rm)
        np.testing.assert_allclose(st.rate, want, rtol=1e-12, atol=1e-15 * rm)
        seen["split"] += abs(st.rate[0] - st.rate[1]) > 0.1 * rm
        # the counter grows by one interval while max |rate| <= rate_tol * cap, else restarts
        ok = np.max(np.abs(st.rate)) <= tol * rm
        calm = calm + interval if ok else 0
        seen["calm"] += ok
        assert sim.calm == calm
    assert seen["split"] >= 5 and 20 <= seen["calm"] <= 380, seen  # both outcomes were checked
    assert sim.state().box[1] / sim.state().box[0] > 1.9
