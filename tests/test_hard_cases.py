"""Numerical stability on hard cases (tracker issue 6): each test asserts no NaN, bounded energy
and the physically expected outcome. CPU backend, 1 thread, f64, tiny N (see conftest.py)."""

import dataclasses
import math

import numpy as np
import pytest

from taichi_dem import config
from taichi_dem.engine import model
from taichi_dem.tools.scenes import dense_scene
from taichi_dem.engine.controller import rate_cap
from taichi_dem.protocol.estimate import estimate_run
from taichi_dem.protocol.initial import random_loose
from taichi_dem.engine.simulation import Simulation, SimulationError, fresh_state
from taichi_dem.geometry import minimum_image

QUIET = dict(warn=lambda *a: None)
BASE = config.Config()
R = BASE.physics.radius
BOX = np.array([20 * R, 20 * R])


def finite_state(sim):
    st = sim.state()
    return all(np.all(np.isfinite(getattr(st, k))) for k in ("position", "velocity", "angular_velocity"))


def overlaps(sim):
    c = sim.contacts()
    return 2 * R - np.sqrt((c.branch**2).sum(1)) if len(c.pairs) else np.zeros(0)


def energy_bound(sim):
    """Kinetic energy a damped cohesive system can reach from rest: every listed pair releasing
    its whole adhesion energy, plus the elastic energy stored at the current overlaps."""
    md = sim.model
    ov = overlaps(sim)
    return int(sim.nl.npairs[None]) * md.adhesion_energy + 0.5 * md.kn * float((ov**2).sum())


# ---- mu = 10: no sliding under compression -----------------------------------------------------
@pytest.mark.parametrize("mu", [10.0])
def test_mu10_compression_no_sliding(mu):
    cfg = BASE.replace(physics={"friction": mu})
    pos, box = dense_scene(60, R, 0.75, seed=3)
    sim = Simulation(cfg, pos, box, **QUIET)
    md = sim.model
    p_ext = 0.32 * md.pressure_scale
    sim.set_servo(p_ext, rate_cap(p_ext, md.mass, cfg.controller.max_inertial_number))
    ke_max = 0.0
    ratio_max = 0.0
    for _ in range(20):
        sim.run(1000)
        assert finite_state(sim)
        ke_max = max(ke_max, sim.kinetic_energy())
        c = sim.contacts()
        fn_contact = c.normal_force + md.pull_off  # DLVO part is -F0 while touching
        assert np.all(fn_contact >= -1e-6 * md.pull_off)
        slid = np.abs(c.tangential_force) / np.maximum(fn_contact, 1e-30)
        ratio_max = max(ratio_max, float(slid.max()) if len(slid) else 0.0)
    assert ke_max < sim.n * 10 * md.adhesion_energy
    # mu = 10 is in effect: contacts carry tangential forces above their normal force (measured
    # up to 2 f_n), which mu = 0.5 would cap at 0.5 f_n; none comes near 10 f_n: nothing slides
    assert 1.0 < ratio_max < 0.5 * mu
    assert len(sim.contacts().pairs) > sim.n  # compressed: a connected packing (z > 2)
    # and it reaches equilibrium at p_ext (measured: calm after ~12,000 more steps)
    assert sim.run(40_000, stop_when_calm=True) < 40_000
    assert sim.pressure() == pytest.approx(p_ext, rel=cfg.loading.pressure_tol)


# ---- sphere mass with the paper's damping (zeta ~ 800) ----------------------------------------
SPHERE = BASE.replace(physics={"mass_model": "sphere"})


def test_sphere_mass_picks_overdamped_step_and_states_run_time():
    md = model.build_model(SPHERE, **QUIET)
    m_eff = md.mass / 2
    zeta = md.cn / (2 * math.sqrt(m_eff * md.kn))
    assert zeta == pytest.approx(798, rel=0.01)
    # overdamped limit ~ 2 m_eff / c (normal mode); the rolling mode (smaller m_eff) is tighter
    assert md.dt_limit <= 2 * m_eff / md.cn * 1.001
    assert md.dt_limit > 0.2 * 2 * m_eff / md.cn
    assert md.dt == pytest.approx(BASE.numerics.dt_safety * md.dt_limit)
    est = estimate_run(SPHERE)
    assert est["steps_needed"] > 1e8 and est["seconds_needed"] > 86400
    # every load step needs more than its budget: the run does max_steps each and says so
    assert est["over_budget"] == 7 and est["steps"] == 7 * SPHERE.loading.max_steps
    msg = est["message"]
    assert "overdamped" in msg and "mass_scaling" in msg and "days" in msg
    assert "7 of the 7 load steps need more than loading.max_steps" in msg
    # the default disc mass needs no hint and is a ~1e6-step program within its budget
    dflt = estimate_run(BASE)
    assert 3e5 < dflt["steps"] < 3e6 and "mass_scaling" not in dflt["message"]
    assert dflt["over_budget"] == 0 and dflt["steps"] == dflt["steps_needed"]
    # the suggested scaling makes it underdamped-ish and ~1000x cheaper
    lam = math.ceil(zeta**2)
    scaled = estimate_run(SPHERE.replace(physics={"mass_scaling": float(lam)}))
    assert scaled["zeta"] == pytest.approx(1.0, rel=0.01)
    assert scaled["steps_needed"] < 1e-2 * est["steps_needed"]


def test_sphere_mass_runs_stably_and_approaches_delta0_without_overshoot():
    sim = Simulation(SPHERE, np.array([[5 * R, 10 * R], [7 * R, 10 * R]]), BOX, **QUIET)
    md = sim.model
    trace = []
    for _ in range(20):
        sim.run(2000)
        assert finite_state(sim)
        trace.append(float(overlaps(sim)[0]))
    trace = np.array(trace)
    assert np.all(np.diff(trace) > 0)  # overdamped: creeps towards delta0 monotonically
    assert 0 < trace[-1] < md.delta0
    assert sim.kinetic_energy() < md.adhesion_energy


# ---- two discs released at the DLVO cap distance (h -> 0) --------------------------------------
@pytest.fixture(scope="module")
def pair_sim():
    return Simulation(BASE, np.array([[5 * R, 10 * R], [8 * R, 10 * R]]), BOX, **QUIET)


@pytest.mark.parametrize("gap_over_R", [0.0, 1e-9, -1e-9])
def test_release_at_dlvo_cap_distance(pair_sim, gap_over_R):
    """h = 0 is where the capped van der Waals force is largest (F(a_c)); just inside and just
    outside contact the force law switches branch. The pair settles at delta0 from either side."""
    sim = pair_sim
    sim.set_state(fresh_state(np.array([[5 * R, 10 * R], [(7 + gap_over_R) * R, 10 * R]]), BOX))
    md = sim.model
    ke = 0.0
    for _ in range(10):
        sim.run(300)
        assert finite_state(sim)
        ke = max(ke, sim.kinetic_energy())
    assert ke <= energy_bound(sim) + md.adhesion_energy
    c = sim.contacts()
    assert c.pairs.tolist() == [[0, 1]]
    assert float(overlaps(sim)[0]) == pytest.approx(md.delta0, rel=1e-3)
    assert sim.kinetic_energy() < 1e-6 * md.adhesion_energy


# ---- fast head-on impact: large overlap, no blow-up; the max_overlap guard ----------------------
def _head_on(cfg, v):
    big = np.array([40 * R, 40 * R])
    x = np.array([[10 * R, 20 * R], [14 * R, 20 * R]])
    sim = Simulation(cfg, x, big, np.array([[v, 0.0], [-v, 0.0]]), **QUIET)
    return sim


def test_fast_head_on_impact_large_overlap_no_blow_up():
    cfg = BASE.replace(physics={"tangential": False})
    md = model.build_model(cfg, **QUIET)
    v = 0.6 * 0.05 * R / md.dt  # 60 % of the speed guard per disc
    sim = _head_on(cfg, v)
    e0 = sim.kinetic_energy()
    worst = 0.0
    for _ in range(200):  # until the pair has touched and separated again
        sim.run(2)
        assert finite_state(sim)
        ov = overlaps(sim)
        worst = max(worst, float(ov.max()) if len(ov) else 0.0)
        assert sim.kinetic_energy() <= e0 * 1.01 + md.adhesion_energy
        if worst > 0 and len(ov) == 0:
            break
    assert worst > 0.3 * R  # a large overlap was reached
    assert worst < md.max_overlap
    st = sim.state()
    dv = st.velocity[1, 0] - st.velocity[0, 0]
    assert len(sim.contacts().pairs) == 0 and dv > 0  # bounced apart
    assert abs(st.velocity[:, 1]).max() == 0.0
    np.testing.assert_allclose(st.velocity.sum(0), 0.0, atol=1e-12 * v)


def test_head_on_impact_beyond_max_overlap_raises_with_last_good_state():
    cfg = BASE.replace(physics={"tangential": False}, numerics={"max_overlap": 0.2})
    md = model.build_model(cfg, **QUIET)
    sim = _head_on(cfg, 0.6 * 0.05 * R / md.dt)
    with pytest.raises(SimulationError) as exc:
        sim.run(2000)
    msg = str(exc.value)
    assert "overlap exceeded numerics.max_overlap" in msg and "last good state" in msg
    st = exc.value.state
    err_step = int(msg.split("stopped at step ")[1].split(":")[0])
    assert st.step < err_step
    assert all(np.all(np.isfinite(getattr(st, k))) for k in ("position", "velocity"))
    gap = np.linalg.norm(st.position[1] - st.position[0]) - 2 * R
    assert gap > -0.2 * R


# ---- periodic boundary crossed thousands of times --------------------------------------------
def test_dimers_cross_periodic_boundary_thousands_of_times():
    """Four adhesive dimers at their equilibrium overlap translate together (uniformly, so they
    never collide) diagonally through a 16R box: bonds, total momentum and wrapped positions stay
    consistent over thousands of boundary crossings (disc crossings counted)."""
    box = np.array([16 * R, 16 * R])
    cfg = BASE.replace(numerics={"skin": 2.0})  # rebuild every ~20 steps at 0.045 R per step
    md = model.build_model(cfg, **QUIET)
    d0 = 2 * R - md.delta0
    a = 0.3
    one = np.array([[0.0, 0.0], [d0 * math.cos(a), d0 * math.sin(a)]])
    x = np.concatenate([one + [2 * R + 8 * R * i, 3 * R + 8 * R * j] for i in (0, 1) for j in (0, 1)])
    vel = 0.03 * R / md.dt * np.array([1.0, 1.0])
    sim = Simulation(cfg, x, box, np.tile(vel, (8, 1)), **QUIET)
    crossings, last = 0, x
    for _ in range(600):  # 3 R per call: a jump of more than half the box is a wrap
        sim.run(100)
        now = sim.state().position
        crossings += int(np.sum(np.abs(now - last) > box / 2))
        last = now
    st = sim.state()
    assert finite_state(sim)
    t = st.time
    # every disc wraps floor((x0 + v t) / L) times per axis on its straight path
    assert crossings == int(np.sum(np.floor((x + vel * t) / box))) > 1500
    assert sim.contacts().pairs.tolist() == [[0, 1], [2, 3], [4, 5], [6, 7]]
    np.testing.assert_allclose(overlaps(sim), md.delta0, rtol=1e-6)
    np.testing.assert_allclose(st.velocity, np.tile(vel, (8, 1)), rtol=1e-9)
    np.testing.assert_allclose(st.angular_velocity, 0.0, atol=1e-9 * np.abs(vel).max() / R)
    expect = np.mod(x + vel * t, box)
    dx = (st.position - expect + box / 2) % box - box / 2
    assert np.all(np.abs(dx) < 1e-6 * R)
    assert np.all((st.position >= 0) & (st.position < box))


def test_gas_momentum_conserved_across_many_crossings(random_discs):
    rng = np.random.default_rng(5)
    box = np.array([16 * R, 16 * R])
    x = random_discs(12, box, R, 2.6 * R, rng)
    md = model.build_model(BASE, **QUIET)
    v = rng.normal(0, 0.005 * R / md.dt, (12, 2)) + 0.01 * R / md.dt * np.array([1.0, -0.5])
    sim = Simulation(BASE, x, box, v, **QUIET)
    p0 = v.sum(0)
    scale = np.abs(v).sum()
    moved, last = np.zeros_like(x), x  # unwrapped displacements
    for k in range(500):  # at most 5 R per call (the speed guard): minimum image unwraps
        sim.run(100)
        st = sim.state()
        moved += minimum_image(st.position - last, box)
        last = st.position
        if k % 50 == 49:
            assert finite_state(sim)
            np.testing.assert_allclose(st.velocity.sum(0), p0, rtol=0, atol=1e-10 * scale)
            assert np.all((st.position >= 0) & (st.position < box))
    # the centre of mass moves with the conserved momentum, p0 t / (n m), 38 box lengths in x
    np.testing.assert_allclose(moved.mean(0), p0 / len(x) * st.time, rtol=1e-8)
    assert moved.mean(0)[0] > 30 * box[0]
    crossings = np.abs(np.floor((x + moved) / box)).sum()
    assert crossings > 12 * 30  # every disc wrapped many times


# ---- compression at the servo's rate cap -----------------------------------------------------
def test_compression_at_maximum_rate_stays_stable():
    """A loose gas under a target pressure far above what it can carry: the servo drives the box at
    its rate cap (that of the highest pressure of the default program) all the way to jamming."""
    pos, box = random_loose(100, R, 0.3, seed=4)
    sim = Simulation(BASE, pos, box, **QUIET)
    md = sim.model
    p_top = max(BASE.loading.P_star) * md.pressure_scale
    cap = rate_cap(p_top, md.mass, BASE.controller.max_inertial_number)
    sim.set_servo(1e6 * p_top, cap)  # error clipped: rate = -cap throughout
    e0 = sim.void_ratio()
    steps = 0
    while sim.void_ratio() > 0.25 and steps < 200_000:
        sim.run(2000)
        steps += 2000
        assert finite_state(sim)
        np.testing.assert_allclose(sim.state().rate, -cap, rtol=1e-12)
        assert sim.kinetic_energy() < sim.n * 1e3 * md.adhesion_energy
    t = sim.state().time
    assert sim.void_ratio() <= 0.25  # compressed from phi 0.3 to phi 0.8
    # at the cap throughout: e + 1 = (e0 + 1) exp(-2 cap t) (to the servo's update interval)
    assert sim.void_ratio() + 1 == pytest.approx((e0 + 1) * math.exp(-2 * cap * t), rel=1e-3)
    assert overlaps(sim).max() < 0.5 * R
    assert sim.pressure() > 0.3 * p_top  # jammed: carries a load of the order of the top step


# ---- very loose and dense starts ---------------------------------------------------------------
def test_very_loose_start_aggregates_and_shrinks():
    pos, box = random_loose(60, R, 0.05, seed=2)
    sim = Simulation(BASE, pos, box, **QUIET)
    md = sim.model
    p_ext = BASE.loading.P_star[0] * md.pressure_scale
    cap = rate_cap(p_ext, md.mass, BASE.controller.max_inertial_number)
    sim.set_servo(p_ext, cap)
    e0 = sim.void_ratio()
    for _ in range(15):
        sim.run(2000)
        assert finite_state(sim)
        assert sim.kinetic_energy() <= energy_bound(sim) + 1e-30
    assert sim.pressure() < p_ext  # a loose gas carries almost nothing: the box shrinks ...
    t = sim.state().time
    assert sim.void_ratio() + 1 == pytest.approx((e0 + 1) * math.exp(-2 * cap * t), rel=1e-3)
    assert len(sim.contacts().pairs) >= 5  # ... and the attraction has formed aggregates


def test_random_loose_refuses_dense_packing():
    with pytest.raises(ValueError, match="0 < phi <= 0.5"):
        random_loose(50, R, 0.85)


def test_dense_start_relaxes_to_target_pressure():
    pos, box = dense_scene(80, R, 0.85, seed=1)
    sim = Simulation(BASE, pos, box, **QUIET)
    md = sim.model
    assert overlaps(sim).max() > 0.02 * R  # lattice spacing 0.98 * 2R: every neighbour overlaps
    p_ext = 0.32 * md.pressure_scale
    sim.set_servo(p_ext, rate_cap(p_ext, md.mass, BASE.controller.max_inertial_number))
    e0 = sim.void_ratio()
    # mean overlap ~0.04 R < delta0 = 0.066 R: adhesion holds the lattice together (tensile)
    assert sim.pressure() < 0 and np.median(overlaps(sim)) < md.delta0
    for _ in range(15):
        sim.run(2000)
        assert finite_state(sim)
        assert sim.kinetic_energy() <= energy_bound(sim) + sim.n * md.adhesion_energy
    # equilibrated at p_ext (measured: calm from ~6,000 steps, p within 3e-6 p_ext at 30,000)
    assert sim.calm >= BASE.loading.window
    assert sim.pressure() == pytest.approx(p_ext, rel=1e-3)
    assert sim.void_ratio() < e0  # compressed a little further
    assert overlaps(sim).max() < 0.3 * R


# ---- time step too large ---------------------------------------------------------------------
def test_dt_above_stability_limit_is_refused():
    limit = model.stability_limit(BASE)
    with pytest.raises(config.ConfigError, match="above the stability limit"):
        model.build_model(BASE.replace(numerics={"dt": 1.01 * limit}), **QUIET)
    model.build_model(BASE.replace(numerics={"dt": 0.99 * limit}), **QUIET)  # accepted


def _expect_stop(sim, max_steps=50_000):
    with pytest.raises(SimulationError) as exc:
        sim.run(max_steps)
    msg = str(exc.value)
    assert "stability limit" in msg and "last good state" in msg
    assert any(s in msg for s in ("moved more than 0.05 R", "became NaN", "overlap exceeded"))
    st = exc.value.state
    err_step = int(msg.split("stopped at step ")[1].split(":")[0])
    assert st.step < err_step
    for k in ("position", "velocity", "angular_velocity", "box"):
        assert np.all(np.isfinite(getattr(st, k))), k
    return st


def test_dt_just_under_two_body_limit_with_many_contacts_is_stopped():
    """dt = 0.95 of the two-body limit is accepted, but a disc with several contacts sees a stiffer
    effective spring: the speed / overlap guards stop the run with the last good state."""
    limit = model.stability_limit(BASE)
    cfg = BASE.replace(numerics={"dt": 0.95 * limit})
    pos, box = dense_scene(60, R, 0.85, seed=2)
    sim = Simulation(cfg, pos, box, **QUIET)
    st = _expect_stop(sim)
    # the last good state restarts cleanly with a safe step
    safe = Simulation(BASE, st.position, st.box, **QUIET)
    assert safe.run(200) == 200 and finite_state(safe)


def test_stiffer_kn_after_construction_is_stopped():
    """A Model whose k_n was raised 400x after the step was chosen (dt now 2x over the limit of
    the stiffer spring)."""
    md = model.build_model(BASE, **QUIET)
    stiff = dataclasses.replace(md, kn=400 * md.kn)
    pos, box = dense_scene(40, R, 0.8, seed=4)
    sim = Simulation(BASE, pos, box, model=stiff, **QUIET)
    _expect_stop(sim)
