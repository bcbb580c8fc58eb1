"""Terms of the step the other engine tests leave out: the affine remap of positions by the box
strain rate, the strain-rate part of the contact relative velocity, the tangential history
carried across neighbour-list rebuilds with disc sorting, and the NaN guard. CPU, 1 thread,
f64, on the Simulations shared through conftest.py."""

import math

import numpy as np
import pytest

import _pair_laws as pair_laws
from taichi_dem.engine.simulation import SimulationError, fresh_state
from taichi_dem.state import State

RATE = np.array([-2.0e3, 1.5e3])  # box strain rate (1/s): ~1e-4 per step at the default dt


def _state(x, box, v=None, rate=(0.0, 0.0)):
    n = len(x)
    return State(position=np.asarray(x, float), velocity=np.zeros((n, 2)) if v is None else v,
                 angular_velocity=np.zeros(n), box=np.asarray(box, float), rate=np.asarray(rate))


def test_affine_remap_of_positions_and_box(sim_full):
    """Discs out of each other's range: x <- (x + v dt) s and L <- L s each step with
    s = 1 + rate dt (README "Box and stress"); the peculiar velocities are untouched."""
    sim = sim_full
    R, dt = sim.model.radius, sim.dt
    box = np.array([20 * R, 20 * R])
    x = np.array([[4 * R, 5 * R], [12 * R, 9 * R], [7 * R, 15 * R]])
    v = np.array([[0.0, 0.0], [0.0, 0.0], [3e-5, -2e-5]])  # disc 2 drifts ~0.2 R
    sim.set_state(_state(x, box, v, RATE))
    sim.run(400)
    st = sim.state()
    s = 1.0 + RATE * dt
    xe, L = x.copy(), box.copy()
    for _ in range(400):  # the recurrence of kick_drift, one step at a time
        xe = (xe + v * dt) * s
        L = L * s
    np.testing.assert_allclose(st.box, L, rtol=1e-12)
    assert np.all(np.abs(st.box / box - 1) > 0.03)  # the box changed by 4-6 %
    np.testing.assert_allclose(st.position, xe, rtol=1e-12)
    np.testing.assert_array_equal(st.velocity, v)
    np.testing.assert_array_equal(st.rate, RATE)  # servo off: the prescribed rate stays


def test_strain_rate_enters_the_contact_velocity(sim_full):
    """Two touching discs at rest in a box straining at rate (rx, ry): the dashpots see the affine
    relative velocity rate * branch, normal and tangential (oblique pair, rx != ry)."""
    sim = sim_full
    md = sim.model
    R = md.radius
    box = np.array([20 * R, 20 * R])
    a = math.radians(35)
    x0 = np.array([8 * R, 8 * R])
    x = np.array([x0, x0 + 1.96 * R * np.array([math.cos(a), math.sin(a)]), [16 * R, 17 * R]])
    rate = np.array([1.0e5, -5.0e4])  # c_n |rate . l| ~ k_n delta / 4; the contact sticks
    sim.set_state(_state(x, box, rate=rate))
    got = sim.contacts()
    rest = (md, x, np.zeros((3, 2)), np.zeros(3), box)
    (i, j, _, fn, ft, _), = pair_laws.pair_forces(*rest, rate=rate)
    (_, _, _, fn_still, _, _), = pair_laws.pair_forces(*rest)
    assert abs(fn - fn_still) > 0.2 * abs(fn_still) and abs(ft) > 0.1 * md.pull_off  # rate matters
    assert abs(ft) < md.mu * (fn + md.pull_off)  # below the Coulomb bound: the dashpot's value
    assert got.pairs.tolist() == [[i, j]]
    assert got.normal_force[0] == pytest.approx(fn, rel=1e-10)
    assert got.tangential_force[0] == pytest.approx(ft, rel=1e-10)


def _contact_trace(sim, x, v, w, box, rebuild_every, calls=60, steps=5):
    """Contacts after each of ``calls`` run(steps) calls from the given state; with
    ``rebuild_every`` a list rebuild with a disc sort is forced before every that many calls."""
    sim.set_state(fresh_state(x, box, v, w))
    sim.set_servo(None)
    out = []
    for k in range(calls):
        if rebuild_every and k % rebuild_every == 0:
            sim._rebuild(sort=True)
        sim.run(steps)
        out.append(sim.contacts())
    return out, sim.nl.rebuilds, sim.particle_id.to_numpy()


def test_history_across_rebuilds_and_disc_sort_gives_the_same_forces(packing):
    """The tangential forces of a run whose neighbour list is rebuilt and its discs re-sorted every
    10 steps equal those of the same run with only the skin-triggered rebuilds: the stretch of each
    contact is carried across (with its sign when the sort reverses the pair)."""
    sim, x, v, w, box = packing
    ref, rebuilds_ref, _ = _contact_trace(sim, x, v, w, box, rebuild_every=0)
    got, rebuilds, order = _contact_trace(sim, x, v, w, box, rebuild_every=2)
    assert rebuilds > rebuilds_ref + 15 and not np.array_equal(order, np.arange(len(x)))
    tol = 1e-9 * sim.model.pull_off
    sticking = 0
    for a, b in zip(ref, got):
        np.testing.assert_array_equal(a.pairs, b.pairs)
        np.testing.assert_allclose(b.normal_force, a.normal_force, rtol=0, atol=tol)
        np.testing.assert_allclose(b.tangential_force, a.tangential_force, rtol=0, atol=tol)
        sticking += int(np.sum(np.abs(a.tangential_force) > 0.01 * sim.model.pull_off))
    assert sticking > 100  # contacts with a real tangential force were compared


def test_nan_stops_the_run_with_the_last_good_state(sim_full):
    """Two discs on the same centre: the force direction is 0/0, the first kick gives NaN
    velocities; the run stops naming NaN and keeps the state before the step."""
    R = sim_full.model.radius
    box = np.array([20 * R, 20 * R])
    x = np.array([[5 * R, 5 * R], [5 * R, 5 * R], [15 * R, 15 * R]])
    sim_full.set_state(fresh_state(x, box))
    with pytest.raises(SimulationError, match="became NaN") as exc:
        sim_full.run(20)
    assert "stopped at step 1:" in str(exc.value)
    st = exc.value.state
    assert st.step == 0
    np.testing.assert_array_equal(st.position, x)
    assert np.all(st.velocity == 0)
