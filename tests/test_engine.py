"""Simulation-level physics: restitution, adhesive equilibrium, friction, Newton's third law,
momentum and energy conservation, stress tensor, derived quantities, blow-up guards and the
compile-time model selection. All on the CPU backend (1 thread, f64) with 2..40 discs."""

import dataclasses
import math

import numpy as np
import pytest

import _pair_laws as pair_laws
from taichi_dem import config
from taichi_dem.engine import forces
from taichi_dem.engine import model
from taichi_dem.engine.simulation import Simulation, SimulationError, fresh_state
from taichi_dem.geometry import minimum_image, unit_tangent

QUIET = dict(warn=lambda *a: None)
BASE = config.Config()
R = BASE.physics.radius
L = 20 * R
BOX = np.array([L, L])


def make(cfg, x, v=None, w=None, box=BOX):
    return Simulation(cfg, np.asarray(x, float), box, v, w, **QUIET)


def analytic_restitution(md):
    m_eff = md.mass / 2
    zeta = md.cn / (2 * math.sqrt(m_eff * md.kn))
    return math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), zeta


def restitutions(sim, v0=1e-4, phases=12):
    """Head-on collisions started at `phases` contact-onset phases within one step."""
    md = sim.model
    e_an, zeta = analytic_restitution(md)
    t_c = math.pi / math.sqrt(md.kn / (md.mass / 2)) / math.sqrt(1 - zeta**2)
    out = []
    for ph in np.arange(phases) / phases:
        gap = 0.01 * R + ph * 2 * v0 * md.dt
        x = [[5 * R, 10 * R], [7 * R + gap, 10 * R]]
        sim.set_state(fresh_state(np.array(x), BOX, np.array([[v0, 0.0], [-v0, 0.0]])))
        sim.run(int((gap / (2 * v0) + 2 * t_c) / md.dt))
        assert len(sim.contacts().pairs) == 0  # separated again
        st = sim.state()
        dv = st.velocity[1] - st.velocity[0]
        assert abs(dv[1]) == 0.0
        out.append(dv[0] / (2 * v0))
    return np.array(out), e_an


# ---- restitution (DLVO off) ---------------------------------------------------------------------
NODLVO = BASE.replace(physics={"dlvo": False, "tangential": False},
                      numerics={"max_overlap": 0.2})  # 0.2 R: the blow-up test below uses it


@pytest.fixture(scope="module")
def sim_plain():
    return make(NODLVO, [[5 * R, 10 * R], [8 * R, 10 * R]])


def test_restitution_default_dt(sim_plain):
    """Default dt (dt_safety 0.1): per-collision error depends on the contact-onset phase (the
    dashpot switches on mid-step); it is up to ~1.8 % here, the phase average is within 0.3 %."""
    e, e_an = restitutions(sim_plain)
    assert e_an == pytest.approx(0.8146, abs=1e-4)  # zeta = 0.065
    assert np.mean(e) == pytest.approx(e_an, rel=3e-3)
    assert np.max(np.abs(e / e_an - 1)) < 0.02


def test_restitution_within_one_percent_at_half_default_dt():
    sim = make(NODLVO.replace(numerics={"dt_safety": 0.05}), [[5 * R, 10 * R], [8 * R, 10 * R]])
    e, e_an = restitutions(sim)
    assert np.max(np.abs(e / e_an - 1)) < 0.01


def test_restitution_with_tangential_on_default_dt():
    """Tangential on: head-on, so no tangential force; its stiffer rolling mode makes the default
    dt 0.055 of the normal limit, and every phase is within 1 %."""
    cfg = BASE.replace(physics={"dlvo": False})
    sim = make(cfg, [[5 * R, 10 * R], [8 * R, 10 * R]])
    e, e_an = restitutions(sim)
    assert np.max(np.abs(e / e_an - 1)) < 0.01
    assert np.all(sim.state().angular_velocity == 0)


def test_dlvo_and_tangential_compiled_out(sim_plain):
    """dlvo = tangential = false: no force across a gap inside the list radius, no torque."""
    x = np.array([[5 * R, 10 * R], [7.1 * R, 10 * R]])
    sim_plain.set_state(fresh_state(x, BOX))
    assert sim_plain.nl.npairs[None] == 1  # 0.1 R gap < skin: listed
    assert np.all(sim_plain.force.to_numpy() == 0)
    # sliding contact with spin: normal force only, torque zero, spin unchanged
    x = np.array([[5 * R, 10 * R], [6.95 * R, 10 * R]])
    v = np.array([[0.0, -1e-4], [0.0, 1e-4]])
    sim_plain.set_state(fresh_state(x, BOX, v, np.array([1e4, -3e4])))
    f = sim_plain.force.to_numpy()
    assert np.all(f[:, 1] == 0) and f[0, 0] < 0
    assert np.all(sim_plain.torque.to_numpy() == 0)
    sim_plain.run(5)
    assert np.all(sim_plain.state().angular_velocity == [1e4, -3e4])
    c = sim_plain.contacts()
    assert np.all(c.tangential_force == 0)


# ---- adhesive pair at rest, friction, stress (default model: DLVO + tangential + rotation) ------
FAR = [15 * R, 3 * R]  # third disc, out of range of the pair (as in conftest.sim_full)


def test_adhesive_pair_settles_at_delta0(sim_full):
    md = sim_full.model
    sim_full.set_state(fresh_state(np.array([[5 * R, 10 * R], [7 * R, 10 * R], FAR]), BOX))
    sim_full.run(2500)
    c = sim_full.contacts()
    assert c.pairs.tolist() == [[0, 1]]
    overlap = 2 * R - np.linalg.norm(c.branch[0])
    assert md.delta0 == pytest.approx(3.31e-10, rel=5e-3)
    assert overlap == pytest.approx(md.delta0, rel=1e-3)
    assert abs(c.normal_force[0]) < 1e-3 * md.pull_off  # contact + DLVO balance
    assert sim_full.kinetic_energy() < 1e-8 * md.adhesion_energy


def _pair_at_delta0(sim, vt):
    """Discs 0, 1 at the adhesive equilibrium, pushed tangentially (relative speed vt along y)."""
    md = sim.model
    x = np.array([[5 * R, 10 * R], [7 * R - md.delta0, 10 * R], FAR])
    v = np.array([[0.0, -vt / 2], [0.0, vt / 2], [0.0, 0.0]])
    sim.set_state(fresh_state(x, BOX, v))


def _friction_trace(sim, steps):
    md = sim.model
    out = []
    for _ in range(steps):
        sim.run(1)
        c = sim.contacts()
        assert c.pairs.tolist() == [[0, 1]]
        # the DLVO part of the normal force is the cap F(0) = -F0 while touching
        fn_contact = c.normal_force[0] + md.pull_off
        out.append((c.tangential_force[0], fn_contact))
    return np.array(out)


def test_friction_slides_at_mu_fn(sim_full):
    md = sim_full.model
    assert md.mu == 0.5
    _pair_at_delta0(sim_full, 2e-3)
    tr = _friction_trace(sim_full, 4)  # (the orbiting pair is pulled apart a few steps later)
    ft, fn = tr[:, 0], tr[:, 1]
    assert np.all(fn > 0)
    assert np.all(np.abs(ft) <= md.mu * fn * (1 + 1e-12))
    # first steps: trial force cs vt = 2e-11 N > mu F0 = 1.7e-11 N: slides on the bound
    np.testing.assert_allclose(np.abs(ft[:2]), md.mu * fn[:2], rtol=1e-12)
    # disc 1 moves +y relative to 0: friction on 0 pushes it along +y = +t (n = +x)
    assert ft[0] > 0
    # the friction torque spins both discs the same way (rolling), reducing the slip
    w = sim_full.state().angular_velocity
    assert w[0] > 0 and w[1] > 0 and w[2] == 0


def test_friction_sticks_below_mu_fn(sim_full):
    md = sim_full.model
    _pair_at_delta0(sim_full, 1e-5)
    tr = _friction_trace(sim_full, 10)
    ft, fn = tr[:, 0], tr[:, 1]
    assert np.all(np.abs(ft) < 0.1 * md.mu * fn)
    assert ft[0] > 0
    h = sim_full.history()
    assert h[0].tolist() == [[0, 1]] and np.any(h[1] != 0)


def test_friction_mu10_sticks_where_mu05_slides():
    cfg = BASE.replace(physics={"friction": 10.0})
    sim = make(cfg, [[5 * R, 10 * R], [7 * R, 10 * R], FAR])
    md = sim.model
    _pair_at_delta0(sim, 2e-3)
    tr = _friction_trace(sim, 4)
    ft, fn = tr[:, 0], tr[:, 1]
    assert np.all(np.abs(ft) < md.mu * fn)
    assert np.max(np.abs(ft) / fn) > 0.5  # above what mu = 0.5 would allow: it sticks


def test_net_friction_bound_slides_at_mu_net_load_and_not_at_zero_load():
    """friction_bound = "net" (compiled): an unloaded adhesive pair (contact spring F0 against the
    DLVO pull -F0) carries no friction; a pair pressed to 2 delta0 (net load F0) slides at
    mu (f_contact - F0), where the "contact" bound (mu f_contact) lets it stick."""
    sims = {b: make(BASE.replace(physics={"friction_bound": b}), [[5 * R, 10 * R], [7 * R, 10 * R], FAR])
            for b in ("contact", "net")}
    assert sims["net"].model.friction_bound == "net"
    md = sims["net"].model
    # unloaded, sheared at a rate whose trial force (2e-13 N) is far below mu F0 (1.7e-11 N)
    _pair_at_delta0(sims["net"], 2e-5)
    tr = _friction_trace(sims["net"], 6)
    assert np.all(np.abs(tr[:, 0]) < 1e-9 * md.mu * md.pull_off)  # the net load is 0 to rounding
    _pair_at_delta0(sims["contact"], 2e-5)
    assert np.all(_friction_trace(sims["contact"], 6)[:, 0] > 0)  # sticks, carries friction
    # loaded: overlap 2 delta0, trial force ks vt dt + cs vt = 1.8e-11 N between mu F0 and mu 2 F0
    for bound, sim in sims.items():
        x = np.array([[5 * R, 10 * R], [7 * R - 2 * md.delta0, 10 * R], FAR])
        sim.set_state(fresh_state(x, BOX, np.array([[0.0, -5e-4], [0.0, 5e-4], [0.0, 0.0]])))
        tr = _friction_trace(sim, 2)
        ft, fc = tr[:, 0], tr[:, 1]
        assert np.all(fc > 1.5 * md.pull_off)
        if bound == "net":
            np.testing.assert_allclose(np.abs(ft), md.mu * (fc - md.pull_off), rtol=1e-12)
        else:
            assert np.all(np.abs(ft) < md.mu * fc * (1 - 1e-3))


@pytest.mark.parametrize("rule,bound", [("cap", "net"), ("cap", "contact"), ("shift", "net")])
def test_pair_forces_of_each_option_equal_the_numpy_twins(rule, bound):
    """The compiled options against the numpy twins on a hand-made state with a pair in the
    "cap" plateau (gap 0.05 R < a_c = 0.1 R) and one at gap 0.3 R, besides two contacts."""
    cfg = BASE.replace(physics={"min_separation_rule": rule, "friction_bound": bound})
    x, v, w = _hand_made()
    x = np.concatenate([x, [[13 * R, 10 * R], [15.05 * R, 10 * R], [13 * R, 12.3 * R]]])
    v = np.concatenate([v, np.zeros((3, 2))])
    w = np.concatenate([w, np.zeros(3)])
    sim = make(cfg, x, v, w)
    md = sim.model
    assert (md.min_separation_rule, md.friction_bound) == (rule, bound)
    rows = pair_laws.pair_forces(md, x, v, w, BOX)
    assert [(i, j) for i, j, *_ in rows] == [(0, 1), (0, 2), (1, 2), (3, 4), (3, 5)]
    F = np.zeros((len(x), 2))
    for i, j, d, fn, ft, f in rows:
        F[i] += f
        F[j] -= f
    got = sim.force.to_numpy()[np.argsort(sim.particle_id.to_numpy())]
    np.testing.assert_allclose(got, F, rtol=1e-10, atol=1e-12 * np.abs(F).max())
    plateau = rows[3][3]  # gap 0.05 R: F(a_c) = -F0 under "cap", F(0.05 R + a_c) under "shift"
    assert plateau == pytest.approx(-md.pull_off, rel=1e-12) if rule == "cap" else plateau > -0.8 * md.pull_off


def _hand_made():
    x0 = np.array([5 * R, 10 * R])
    x1 = x0 + [2 * R - 0.05 * R, 0]
    a = math.radians(70)
    x2 = x0 + (2 * R - 0.03 * R) * np.array([math.cos(a), math.sin(a)])
    x = np.array([x0, x1, x2])
    v = np.array([[1e-5, -2e-5], [-3e-5, 1e-5], [0.0, 4e-5]])
    w = np.array([2e3, -1e3, 5e2])
    return x, v, w


def test_stress_tensor_and_contacts_of_hand_made_configuration(sim_full):
    md = sim_full.model
    x, v, w = _hand_made()
    sim_full.set_state(fresh_state(x, BOX, v, w))
    rows = pair_laws.pair_forces(md, x, v, w, BOX)
    assert [(i, j) for i, j, *_ in rows] == [(0, 1), (0, 2), (1, 2)]  # 1-2: DLVO only
    area = L * L
    sigma = np.zeros((2, 2))
    for i, j, d, fn, ft, f in rows:
        sigma -= np.outer(f, d) / area
    sigma += md.mass * np.einsum("ni,nj->ij", v, v) / area
    sigma = 0.5 * (sigma + sigma.T)
    got = sim_full.stress_tensor()
    scale = np.abs(sigma).max()
    np.testing.assert_allclose(got, sigma, rtol=1e-10, atol=1e-12 * scale)
    assert got[0, 1] == got[1, 0]
    assert sim_full.pressure() == pytest.approx(0.5 * np.trace(sigma), rel=1e-10)
    # contacts(): touching pairs only, original ids, forces and branch vectors
    c = sim_full.contacts()
    assert c.pairs.tolist() == [[0, 1], [0, 2]]
    for k, (i, j, d, fn, ft, f) in enumerate(rows[:2]):
        assert c.normal_force[k] == pytest.approx(fn, rel=1e-10)
        assert c.tangential_force[k] == pytest.approx(ft, rel=1e-10, abs=1e-25)
        np.testing.assert_allclose(c.branch[k], d, rtol=1e-12)
    assert np.all(c.tangential_force != 0)
    # per-disc forces and torques are the sums of the pair forces
    F = np.zeros((3, 2))
    T = np.zeros(3)
    for i, j, d, fn, ft, f in rows:
        F[i] += f
        F[j] -= f
        T[i] += R * ft
        T[j] += R * ft
    pid = sim_full.particle_id.to_numpy()
    np.testing.assert_allclose(sim_full.force.to_numpy()[np.argsort(pid)], F, rtol=1e-10,
                               atol=1e-12 * np.abs(F).max())
    np.testing.assert_allclose(sim_full.torque.to_numpy()[np.argsort(pid)], T, rtol=1e-10,
                               atol=1e-12 * np.abs(T).max())
    # coordination, void ratio, kinetic energy, max overlap
    assert sim_full.coordination().tolist() == [2, 1, 1]
    e = (L * L - 3 * math.pi * R**2) / (3 * math.pi * R**2)
    assert sim_full.void_ratio() == pytest.approx(e, rel=1e-14)
    ke = 0.5 * md.mass * np.sum(v**2) + 0.5 * md.inertia * np.sum(w**2)
    assert sim_full.kinetic_energy() == pytest.approx(ke, rel=1e-12)
    assert sim_full.max_overlap() == pytest.approx(0.05 * R, rel=1e-9)


def test_state_round_trip_with_history(sim_full):
    """set_state(state()) including the tangential history reproduces the forces: those of the
    numpy pair laws at the stored state with the stored spring stretch (set_state evaluates them
    without advancing the history), pair by pair and summed per disc."""
    md = sim_full.model
    _pair_at_delta0(sim_full, 1e-5)
    sim_full.run(40)
    st = sim_full.state()
    assert st.history_pairs.tolist() == [[0, 1]]
    sim_full.set_state(st)
    h = sim_full.history()
    np.testing.assert_array_equal(h[0], st.history_pairs)
    np.testing.assert_allclose(h[1], st.history_displacement, rtol=1e-12)
    d = minimum_image(st.position[1:2] - st.position[:1], st.box)
    xi = float(st.history_displacement[0] @ unit_tangent(d)[0])  # the scalar stretch along t
    rows = pair_laws.pair_forces(md, st.position, st.velocity, st.angular_velocity, st.box,
                              stretch={(0, 1): xi})
    (i, j, _, fn, ft, f), = rows
    assert abs(md.ks * xi) > 0.5 * abs(ft)  # the spring, not the dashpot, carries the force
    c = sim_full.contacts()
    assert c.normal_force[0] == pytest.approx(fn, rel=1e-10)
    assert c.tangential_force[0] == pytest.approx(ft, rel=1e-10)
    F = np.zeros((3, 2))
    F[0], F[1] = f, -f
    pid = sim_full.particle_id.to_numpy()
    np.testing.assert_allclose(sim_full.force.to_numpy()[np.argsort(pid)], F, rtol=1e-10,
                               atol=1e-12 * np.abs(F).max())
    np.testing.assert_allclose(sim_full.torque.to_numpy()[np.argsort(pid)], [R * ft, R * ft, 0.0],
                               rtol=1e-10)


@pytest.mark.parametrize("reverse", [False, True])
def test_tangential_history_survives_disc_sorting_and_state_round_trip(reverse):
    """The scalar tangential stretch is the same seen from either disc of a pair. A sheared
    sticking pair whose slot order flips when the discs are sorted by cell (``reverse``: the right
    disc has the lower id, the sort puts the left one first) keeps its friction force through a
    sorted rebuild, ``state()`` -> ``set_state`` and ``contacts()`` (regression: each of the
    three flipped the stretch of such pairs, so every snapshot reload and every sort kicked the
    packing)."""
    cfg = BASE.replace(numerics={"sort_every": 1})
    x = np.array([[5 * R, 10 * R], [7 * R - 3.3e-10, 10 * R], FAR])
    if reverse:
        x = x[[1, 0, 2]]
    right = int(np.argmax(x[:2, 0]))
    v = np.zeros((3, 2))
    v[right, 1], v[1 - right, 1] = 1e-5, -1e-5
    sim = make(cfg, x, v)
    sim.run(20)

    def friction():  # y force on the right disc (the pair's only force along y), and contacts()
        c = sim.contacts()
        st = sim.state(history=False)
        i, j = c.pairs[0]
        nrm = c.branch[0] / np.linalg.norm(c.branch[0])
        f = sim.disc_forces()
        assert f[i] @ np.array([-nrm[1], nrm[0]]) == pytest.approx(c.tangential_force[0], rel=1e-12)
        assert st.position[right, 0] > st.position[1 - right, 0]
        return f[right, 1]

    before = friction()
    assert abs(before) > 1e-13  # a stretched spring (it oscillates with the spins)
    sim._rebuild(sort=True)
    sim._compute_forces(sim.nl.pb, 0)
    if reverse:
        assert sim.particle_id.to_numpy()[:2].tolist() == [1, 0]  # the pair's slot order flipped
    after_sort = friction()
    sim.set_state(sim.state())
    after_reload = friction()
    # hist_dt = 0 in the re-evaluation: the dashpot sees the full-step velocity (2 %)
    assert after_sort == pytest.approx(before, rel=0.05)
    assert after_reload == pytest.approx(after_sort, rel=1e-12)


# ---- Newton's third law and momentum in a random periodic packing (conftest.packing) ----------
def test_newton_third_law_and_momentum(packing):
    sim, x, v, w, box = packing
    sim.set_state(fresh_state(x, box, v, w))
    sim.set_servo(None)
    md = sim.model
    p0 = md.mass * v.sum(axis=0)
    pscale = md.mass * np.abs(v).sum()
    touched = 0
    for _ in range(10):
        sim.run(200)
        F = sim.force.to_numpy()
        fscale = np.abs(F).sum()
        assert fscale > 0
        assert np.all(np.abs(F.sum(axis=0)) <= 1e-13 * fscale)
        p = md.mass * sim.state().velocity.sum(axis=0)
        np.testing.assert_allclose(p, p0, rtol=0, atol=1e-12 * pscale)
        touched = max(touched, len(sim.contacts().pairs))
    assert touched >= 5  # the check saw real contacts
    assert np.all(sim.state().box == box)
    assert sim.nl.rebuilds > 1


def _buffer_mismatch(sim):
    """Relative difference between the per-disc forces and the sums of the pair buffer."""
    F = sim.force.to_numpy()
    k = int(sim.nl.npairs[None])
    pi = sim.nl.pb.pair_i.to_numpy()[:k]
    pj = sim.nl.pb.pair_j.to_numpy()[:k]
    pf = sim.nl.pb.force.to_numpy()[:k]
    G = np.zeros_like(F)
    np.add.at(G, pi, pf)
    np.add.at(G, pj, -pf)
    return np.abs(F - G).max() / np.abs(F).max()


def test_pair_buffer_matches_list_after_run(packing):
    """After run() returns, the pair buffer's forces belong to the current list (+f on i, -f on j
    sum to the per-disc forces), also when the chunk ended with a neighbour-list rebuild."""
    sim, x, v, w, box = packing
    sim.set_state(fresh_state(x, box, v, w))
    bad = []
    for _ in range(120):
        r0 = sim.nl.rebuilds
        sim.run(1)
        mis = _buffer_mismatch(sim)
        if mis > 1e-12:
            bad.append((sim.step, sim.nl.rebuilds - r0, mis))
    assert not bad, f"stale pair buffer after run() (step, rebuilt, mismatch): {bad[:5]}"


def test_observers_consistent_after_run(random_discs):
    """Undamped, frictionless: contact forces and stress are functions of the positions only,
    so contacts() and stress_tensor() after any run() must equal the numpy laws."""
    cfg = BASE.replace(physics={"cn": 0.0, "cs": 0.0, "tangential": False},
                       numerics={"dlvo_table": 0})
    rng = np.random.default_rng(5)
    n = 30
    side = math.sqrt(n * math.pi * R**2 / 0.45)
    box = np.array([side, side])
    x = random_discs(n, box, R, 1.99 * R, rng)
    sim = Simulation(cfg, x, box, rng.normal(0, 2e-4, (n, 2)), **QUIET)
    md = sim.model
    bad = []
    for call in range(60):
        r0 = sim.nl.rebuilds
        sim.run(1 + call % 7)
        st = sim.state()
        p, b = st.position, st.box
        i, j = np.triu_indices(n, 1)
        d = p[j] - p[i]
        d -= b * np.round(d / b)
        r = np.sqrt(np.einsum("ij,ij->i", d, d))
        h = r - 2 * R
        fn = (forces.dlvo_force_np(h, md.vdw, md.edl, md.kappa, md.a_c, md.h_on, md.h_cut,
                                   md.min_separation_rule)
              + md.kn * np.maximum(-h, 0))
        f_i = -(fn / r)[:, None] * d
        sigma = -np.einsum("ka,kb->ab", f_i, d) / (b[0] * b[1])
        sigma += md.mass * np.einsum("na,nb->ab", st.velocity, st.velocity) / (b[0] * b[1])
        got = sim.stress_tensor()
        c = sim.contacts()
        touch = {(int(a), int(bb)): f for a, bb, f in zip(i[h < 0], j[h < 0], fn[h < 0])}
        want = np.array([touch[tuple(pq)] for pq in c.pairs.tolist()])
        ok = (np.allclose(got, sigma, rtol=1e-9, atol=1e-9 * np.abs(sigma).max())
              and np.allclose(c.normal_force, want, rtol=1e-9, atol=1e-9 * md.pull_off))
        if not ok:
            bad.append((sim.step, sim.nl.rebuilds - r0))
    assert not bad, f"contacts()/stress_tensor() stale after run() at (step, rebuilds): {bad[:8]}"


# ---- energy conservation without damping: second order in dt ------------------------------------
def _energy(sim):
    md = sim.model
    st = sim.state()
    x, box = st.position, st.box
    ke = 0.5 * md.mass * np.sum(st.velocity ** 2)
    i, j = np.triu_indices(len(x), 1)
    d = x[j] - x[i]
    d -= box * np.round(d / box)
    h = np.sqrt(np.einsum("ij,ij->i", d, d)) - 2 * R
    pe = 0.5 * md.kn * np.sum(np.maximum(-h, 0) ** 2)
    pe += sum(forces.dlvo_energy_np(g, md.vdw, md.edl, md.kappa, md.a_c, md.h_on, md.h_cut,
                                    md.min_separation_rule, n=20001)
              for g in h if g < md.h_cut)
    return ke + pe


def test_energy_drift_second_order():
    undamped = BASE.replace(physics={"cn": 0.0, "cs": 0.0, "tangential": False},
                            numerics={"dlvo_table": 0})
    limit = model.build_model(undamped).dt_limit
    x = np.array([[5 * R, 10 * R], [7.3 * R, 10 * R]])  # at rest, 0.3 R apart: attract, bounce
    drift = []
    T = 2e-5  # several bounces through the contact and the DLVO switch region
    for dt in (0.1 * limit, 0.05 * limit):
        sim = make(undamped.replace(numerics={"dt": dt}), x)
        e0 = _energy(sim)
        assert e0 < 0
        steps = int(round(T / dt)) // 40
        dev = []
        saw_contact = False
        for _ in range(40):
            sim.run(steps)
            dev.append(_energy(sim) - e0)
            saw_contact |= sim.max_overlap() > 0
        assert saw_contact
        drift.append(np.max(np.abs(dev)))
    ratio = drift[0] / drift[1]
    assert 3.0 < ratio < 5.0, (drift, ratio)
    assert drift[0] < 0.2 * abs(e0)


# ---- blow-up guards --------------------------------------------------------------------------
def test_too_fast_stops_with_last_good_state(sim_plain):
    md = sim_plain.model
    vmax = 0.05 * R / md.dt
    x = np.array([[5 * R, 10 * R], [12 * R, 10 * R]])
    v = np.array([[3 * vmax, 0.0], [0.0, 0.0]])
    sim_plain.set_state(fresh_state(x, BOX, v))
    with pytest.raises(SimulationError) as exc:
        sim_plain.run(50)
    msg = str(exc.value)
    assert "moved more than 0.05 R" in msg and "stability limit" in msg and "step 1" in msg
    st = exc.value.state
    assert st.step == 0
    np.testing.assert_array_equal(st.position, x)
    np.testing.assert_array_equal(st.velocity, v)


def test_overlap_guard_mid_run(sim_plain):
    """max_overlap = 0.2 R here: a 1e-3 m/s head-on collision reaches ~0.3 R."""
    big = np.array([40 * R, 40 * R])
    x = np.array([[5 * R, 20 * R], [15 * R, 20 * R]])
    v = np.array([[1e-3, 0.0], [-1e-3, 0.0]])
    sim_plain.set_state(fresh_state(x, big, v))
    sim_plain.run(100)
    good = sim_plain.state()
    with pytest.raises(SimulationError) as exc:
        sim_plain.run(1000)
    assert "overlap exceeded numerics.max_overlap" in str(exc.value)
    st = exc.value.state
    err_step = int(str(exc.value).split("stopped at step ")[1].split(":")[0])
    # chunks end at list rebuilds too: the last good state is the start of the failing chunk
    assert good.step <= st.step < err_step and np.all(np.isfinite(st.position))
    assert f"last good state (step {st.step})" in str(exc.value)
    gap = np.linalg.norm(st.position[1] - st.position[0]) - 2 * R
    assert gap > -0.2 * R
    # the last good state restarts cleanly
    sim_plain.set_state(dataclasses.replace(st, velocity=np.zeros((2, 2)), angular_velocity=np.zeros(2)))
    assert sim_plain.run(10) == 10


def test_bad_state_is_refused(sim_plain):
    x = np.array([[5 * R, 10 * R], [np.nan, 10 * R]])
    with pytest.raises(ValueError, match="position"):
        sim_plain.set_state(fresh_state(x, BOX))
    with pytest.raises(ValueError, match="smaller than 2 r_list"):
        sim_plain.set_state(fresh_state(np.array([[R, R], [4 * R, R]]), np.array([3 * R, 3 * R])))


def test_rotation_compiled_out():
    cfg = BASE.replace(physics={"rotation": False})
    x = np.array([[5 * R, 10 * R], [6.95 * R, 10 * R]])
    v = np.array([[0.0, -1e-4], [0.0, 1e-4]])
    sim = make(cfg, x, v)
    sim.run(5)
    assert np.all(sim.state().angular_velocity == 0)
    assert np.all(sim.torque.to_numpy() == 0)  # no torque summed when rotation is off
    assert sim.contacts().tangential_force[0] != 0
