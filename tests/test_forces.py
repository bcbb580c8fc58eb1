"""Force laws: each @ti.func equals its numpy twin, and the DLVO law equals -dU/dh of eq. 1, for
both minimum-separation rules ("shift", "cap") and both friction bounds ("contact", "net")."""


import numpy as np
import pytest
import taichi as ti

import _eq1 as eq1
from taichi_dem import config
from taichi_dem.engine import controller
from taichi_dem.engine import forces
from taichi_dem.engine import model
from taichi_dem.protocol import program

MODEL = model.build_model(config.Config())
DL = (MODEL.vdw, MODEL.edl, MODEL.kappa, MODEL.a_c, MODEL.h_on, MODEL.h_cut, "shift")
DLC = DL[:-1] + ("cap",)
RULES = {"shift": DL, "cap": DLC}
R = MODEL.radius
RNG = np.random.default_rng(12345)


# ---- tiny kernels evaluating the ti.funcs over arrays ------------------------------------------

@ti.kernel
def _dlvo_k(h: ti.types.ndarray(), out: ti.types.ndarray(), vdw: ti.f64, edl: ti.f64,
            kappa: ti.f64, a_c: ti.f64, h_on: ti.f64, h_cut: ti.f64, rule: ti.template()):
    for i in range(h.shape[0]):
        out[i] = forces.dlvo_force(h[i], vdw, edl, kappa, a_c, h_on, h_cut, rule)


@ti.kernel
def _dlvo_tab_k(h: ti.types.ndarray(), out: ti.types.ndarray(), table: ti.template(),
                n: ti.template(), inv_dh: ti.f64, h0: ti.template()):
    for b in range(h.shape[0] // 8):  # lanes of 8 (h.size is a multiple of 8)
        g = ti.Vector([h[8 * b + c] for c in ti.static(range(8))])
        f = forces.dlvo_force_tabulated(g, table, n, inv_dh, h0)
        for c in ti.static(range(8)):
            out[8 * b + c] = f[c]


@ti.kernel
def _bound_k(fc: ti.types.ndarray(), fd: ti.types.ndarray(), out: ti.types.ndarray(),
             bound: ti.template()):
    for i in range(fc.shape[0]):
        out[i] = forces.friction_normal_force(fc[i], fd[i], bound)


@ti.kernel
def _normal_k(ov: ti.types.ndarray(), vn: ti.types.ndarray(), out: ti.types.ndarray(),
              kn: ti.f64, cn: ti.f64):
    for i in range(ov.shape[0]):
        out[i] = forces.normal_contact_force(ov[i], vn[i], kn, cn)


@ti.kernel
def _tang_k(xi: ti.types.ndarray(), vt: ti.types.ndarray(), fn: ti.types.ndarray(),
            ft: ti.types.ndarray(), xo: ti.types.ndarray(), dt: ti.f64, ks: ti.f64, cs: ti.f64,
            mu: ti.f64):
    for i in range(xi.shape[0]):
        f, x = forces.tangential_force(xi[i], vt[i], dt, fn[i], ks, cs, mu)
        ft[i] = f
        xo[i] = x


@ti.kernel
def _servo_k(s: ti.types.ndarray(), out: ti.types.ndarray(), p_ext: ti.f64, gain: ti.f64,
             rate_max: ti.f64):
    for i in range(s.shape[0]):
        out[i] = controller.servo_rate(s[i], p_ext, gain, rate_max)


def dlvo_ti(h, dl=DL):
    h = np.ascontiguousarray(h, dtype=np.float64)
    out = np.zeros_like(h)
    _dlvo_k(h, out, *dl)
    return out


@pytest.mark.parametrize("rule", ["shift", "cap"])
def test_dlvo_ti_equals_numpy(rule):
    dl = RULES[rule]
    h = np.concatenate([RNG.uniform(-0.5 * R, 1.5 * MODEL.h_cut, 5000),
                        [-R, 0.0, 0.5 * MODEL.a_c, MODEL.a_c, MODEL.h_on, MODEL.h_cut, 2 * MODEL.h_cut]])
    np.testing.assert_allclose(dlvo_ti(h, dl), forces.dlvo_force_np(h, *dl), rtol=1e-13, atol=1e-30)
    # another parameter set (short cut-off, no double layer)
    dl2 = (MODEL.vdw * 3, 0.0, MODEL.kappa, 0.2 * MODEL.a_c, 0.3 * R, 0.6 * R, rule)
    np.testing.assert_allclose(dlvo_ti(h, dl2), forces.dlvo_force_np(h, *dl2), rtol=1e-13, atol=1e-30)


def test_gap_of_each_rule():
    a_c = MODEL.a_c
    h = np.array([-R, -1e-12, 0.0, 0.3 * a_c, a_c, 2 * a_c, R])
    np.testing.assert_array_equal(forces.dlvo_gap_np(h, a_c, "shift"), np.maximum(h, 0) + a_c)
    np.testing.assert_array_equal(forces.dlvo_gap_np(h, a_c, "cap"), [a_c] * 5 + [2 * a_c, R])
    with pytest.raises(ValueError, match="rule = 'clamp'"):
        forces.dlvo_gap_np(h, a_c, "clamp")


@pytest.mark.parametrize("rule", ["shift", "cap"])
def test_dlvo_is_minus_derivative_of_eq1(rule):
    vdw, edl, kappa, a_c, h_on, _, _ = DL
    lo = 0.0 if rule == "shift" else a_c  # the law leaves its plateau here
    h = np.linspace(lo, h_on, 400, endpoint=False)[1:]
    eps = 1e-4 * a_c
    g = h + a_c if rule == "shift" else h
    num = -(forces.dlvo_potential_np(g + eps, vdw, edl, kappa)
            - forces.dlvo_potential_np(g - eps, vdw, edl, kappa)) / (2 * eps)
    f = forces.dlvo_force_np(h, *RULES[rule])
    np.testing.assert_allclose(f, num, rtol=1e-6)
    np.testing.assert_allclose(dlvo_ti(h, RULES[rule]), num, rtol=1e-6)
    # eq. 1 magnitudes of the physics notes: attraction 3.33e-11 N, double layer 2.60e-13 N
    assert vdw / a_c**2 == pytest.approx(3.33e-11, rel=2e-3)
    assert edl * np.exp(-kappa * a_c) == pytest.approx(2.60e-13, rel=5e-3)
    assert np.all(f < 0)  # net attraction at every gap: no barrier


def test_dlvo_force_equals_eq1_from_table1():
    """The whole law (cap, eq. 1, switch, zero beyond the cutoff) against eq. 1 differentiated
    from the paper's parameters (tests/_eq1.py), in numpy and in the Taichi function."""
    h = np.concatenate([np.linspace(-0.3 * R, 1.2 * MODEL.h_cut, 2001), [MODEL.h_on, MODEL.h_cut]])
    want = eq1.force(h, config.Config().physics)
    tol = dict(rtol=1e-12, atol=1e-15 * MODEL.pull_off)  # atol: the switch's cancellation at h_cut
    np.testing.assert_allclose(forces.dlvo_force_np(h, *DL), want, **tol)
    np.testing.assert_allclose(dlvo_ti(h), want, **tol)


@pytest.mark.parametrize("rule", ["shift", "cap"])
def test_dlvo_energy_is_potential_of_force(rule):
    dl = RULES[rule]
    h = np.concatenate([np.linspace(-0.2 * R, MODEL.h_cut, 23)[1:-1], [0.5 * MODEL.a_c, 2 * MODEL.a_c]])
    eps = 1e-6 * R
    for x in h:
        up = forces.dlvo_energy_np(x + eps, *dl, n=20001)
        dn = forces.dlvo_energy_np(x - eps, *dl, n=20001)
        assert -(up - dn) / (2 * eps) == pytest.approx(float(forces.dlvo_force_np(x, *dl)), rel=1e-4)
    assert forces.dlvo_energy_np(MODEL.h_cut, *dl) == 0.0
    # against adaptive quadrature of the force (breakpoints at the kinks)
    from scipy import integrate

    pts = [MODEL.a_c, MODEL.h_on]
    for x in (0.0, 0.3 * MODEL.a_c, 3 * MODEL.a_c):
        ref = integrate.quad(lambda t: float(forces.dlvo_force_np(t, *dl)), x, MODEL.h_cut,
                             points=[p for p in pts if p > x], epsabs=0, epsrel=1e-12, limit=200)[0]
        assert forces.dlvo_energy_np(x, *dl) == pytest.approx(ref, rel=1e-6)


@pytest.mark.parametrize("rule", ["shift", "cap"])
def test_well_depth_against_independent_estimate(rule):
    """Work to separate an unloaded pair from touching to infinity: A R/(12 a_c) = 1.66e-20 J
    ("shift") and F0 a_c + A R/(12 a_c) = 3.31e-20 J ("cap": the plateau 0..a_c adds F0 a_c),
    up to the double layer (0.5 %) and the cut-off correction, which the switch removes: between
    the attraction beyond h_cut and beyond h_on."""
    vdw, edl, kappa, a_c, h_on, h_cut, _ = DL
    f0 = MODEL.pull_off
    plateau = f0 * a_c if rule == "cap" else 0.0
    estimate = vdw / a_c + plateau  # A R / (12 a_c) [+ F0 a_c]
    assert estimate == pytest.approx(1.66e-20 if rule == "shift" else 3.31e-20, rel=5e-3)
    edl_work = edl / kappa * np.exp(-kappa * a_c)  # the double layer's part, 7.9e-23 J
    off = a_c if rule == "shift" else 0.0  # g = h + off on the smooth part
    well = -forces.dlvo_energy_np(0.0, *RULES[rule])
    assert estimate - edl_work - vdw / (h_on + off) < well < estimate - edl_work - vdw / (h_cut + off)
    # without the cut-off (switch from 1000 R on): the estimate itself
    far = (vdw, edl, kappa, a_c, 1000 * R, 2000 * R, rule)
    well_far = -forces.dlvo_energy_np(0.0, *far)
    assert well_far == pytest.approx(estimate - edl_work, rel=2e-4)
    assert well_far == pytest.approx(1.66e-20 if rule == "shift" else 3.31e-20, rel=3e-3)
    print(f"{rule}: well depth {well:.4g} J with the default cut-off, {well_far:.4g} J without")


def test_cap_well_is_about_twice_the_shift_well_and_adhesion_energy_follows():
    shift = model.build_model(config.Config())
    cap = model.build_model(config.Config().replace(physics={"min_separation_rule": "cap"}))
    assert cap.min_separation_rule == "cap" and shift.min_separation_rule == "shift"
    assert cap.pull_off == shift.pull_off  # same F0 at contact
    wells = []
    for md in (shift, cap):  # adhesion energy = well depth + the spring energy at delta0
        wells.append(-forces.dlvo_energy_np(0.0, md.vdw, md.edl, md.kappa, md.a_c, md.h_on,
                                            md.h_cut, md.min_separation_rule))
        assert md.adhesion_energy == pytest.approx(wells[-1] + 0.5 * md.pull_off * md.delta0, rel=1e-12)
        assert md.energy_scale == md.adhesion_energy
    # measured: wells 1.459e-20 and 3.085e-20 J (ratio 2.11), adhesion energies 2.006e-20 and
    # 3.632e-20 J (ratio 1.81: both add the spring energy F0 delta0 / 2 = 5.5e-21 J)
    assert 1.9 < wells[1] / wells[0] < 2.3
    assert 1.7 < cap.adhesion_energy / shift.adhesion_energy < 1.9
    # the difference is the plateau F0 a_c, up to how differently the switch cuts the two tails
    vdw, a_c, h_on = shift.vdw, shift.a_c, shift.h_on
    assert abs(cap.adhesion_energy - shift.adhesion_energy - shift.pull_off * a_c) < vdw / h_on - vdw / (h_on + a_c)


def test_dlvo_energy_equals_eq1_quadrature():
    """"shift" (the default): the energy against eq. 1 integrated from the Table 1 parameters."""
    h = np.linspace(-0.2 * R, MODEL.h_cut, 23)[1:-1]
    eps = 1e-6 * R
    for x in h:
        up = forces.dlvo_energy_np(x + eps, *DL, n=20001)
        dn = forces.dlvo_energy_np(x - eps, *DL, n=20001)
        assert -(up - dn) / (2 * eps) == pytest.approx(float(forces.dlvo_force_np(x, *DL)), rel=1e-4)
    # its value: eq. 1 integrated by quadrature from the Table 1 parameters (tests/_eq1.py),
    # also just inside the cutoff, where it must vanish continuously
    phys = config.Config().physics
    for x in (*h[::4], MODEL.h_cut * (1 - 1e-3)):
        assert forces.dlvo_energy_np(x, *DL, n=20001) == pytest.approx(eq1.energy(x, phys), rel=1e-6)
    # the adhesion energy: pull a pair at rest at delta0 apart, -U(0) + F0 delta0 / 2
    f0 = -float(eq1.force(0.0, phys))
    assert MODEL.adhesion_energy == pytest.approx(-eq1.energy(0.0, phys) + f0**2 / (2 * phys.kn),
                                                  rel=1e-6)


@pytest.mark.parametrize("rule", ["shift", "cap"])
def test_dlvo_continuity_plateau_and_cutoff(rule):
    dl = RULES[rule]
    a_c = MODEL.a_c
    f0 = float(forces.dlvo_force_np(0.0, *dl))
    assert f0 == pytest.approx(-MODEL.pull_off, rel=1e-15)  # both rules: F0 at contact
    if rule == "shift":  # the pull-off force F0 is eq. 1 at g = a_c, from the Table 1 parameters
        want = float(eq1.force(0.0, config.Config().physics))
        assert want == pytest.approx(-3.31e-11, rel=2e-3)
        assert f0 == pytest.approx(want, rel=1e-12)
    tiny = 1e-9 * R
    # continuous at contact and constant (the plateau) for h < 0, and under "cap" up to a_c
    top = 0.0 if rule == "shift" else a_c
    assert float(forces.dlvo_force_np(-tiny, *dl)) == f0
    assert float(forces.dlvo_force_np(top + tiny, *dl)) == pytest.approx(f0, rel=1e-7)
    hneg = top - RNG.uniform(0, R, 100)
    assert np.all(forces.dlvo_force_np(hneg, *dl) == f0)
    assert np.all(dlvo_ti(hneg, dl) == f0)
    if rule == "cap":  # eq. 1 itself above a_c: the shift law moved back by a_c
        hh = np.linspace(a_c, 0.4 * MODEL.h_on, 50)
        np.testing.assert_allclose(forces.dlvo_force_np(hh, *DLC),
                                   forces.dlvo_force_np(hh - a_c, *DL), rtol=1e-14)
    # smooth switch: no jump at h_on, zero from h_cut on, C1 at h_cut
    hc, ho = MODEL.h_cut, MODEL.h_on
    assert float(forces.dlvo_force_np(ho + tiny, *dl)) == pytest.approx(
        float(forces.dlvo_force_np(ho - tiny, *dl)), rel=1e-6)
    assert abs(float(forces.dlvo_force_np(hc - tiny, *dl))) < 1e-12 * abs(f0)
    assert np.all(forces.dlvo_force_np(np.linspace(hc, 3 * hc, 50), *dl) == 0)
    assert np.all(dlvo_ti(np.linspace(hc, 3 * hc, 50), dl) == 0)
    # no jump anywhere: max step between neighbouring samples is the smooth-slope bound
    hs = np.linspace(-0.1 * R, 1.2 * hc, 200001)
    f = forces.dlvo_force_np(hs, *dl)
    slope = np.max(np.abs(np.diff(f))) / (hs[1] - hs[0])
    assert slope <= 1.01 * 2 * MODEL.vdw / MODEL.a_c**3  # |dF/dh| of vdW at contact bounds it


def dlvo_tab_ti(h, fld, ntab, h0):
    """The tabulated law in lanes of 8 over h (padded to a multiple of 8)."""
    hp = np.zeros(-(-len(h) // 8) * 8)
    hp[: len(h)] = h
    out = np.zeros_like(hp)
    _dlvo_tab_k(hp, out, fld, ntab, ntab / (MODEL.h_cut - h0), h0)
    return out[: len(h)]


def _table_field(table):
    fld = ti.field(ti.f64, len(table))
    fld.from_numpy(table)
    return fld


@pytest.mark.parametrize("rule", ["shift", "cap"])
@pytest.mark.parametrize("ntab", [2048, 64])
def test_tabulated_equals_twin_and_direct(ntab, rule):
    dl = RULES[rule]
    h0 = forces.dlvo_table_start(MODEL.a_c, rule)
    assert h0 == (MODEL.a_c if rule == "cap" else 0.0)
    table = forces.dlvo_table_np(ntab, *dl)
    fld = _table_field(table)
    h = np.concatenate([RNG.uniform(-0.3 * R, 1.3 * MODEL.h_cut, 5000),
                        np.linspace(h0, MODEL.h_cut, ntab + 1), [-R, 0.5 * MODEL.a_c, 2 * MODEL.h_cut]])
    out = dlvo_tab_ti(h, fld, ntab, h0)
    twin = forces.dlvo_force_tabulated_np(h, table, h0, MODEL.h_cut)
    f0 = abs(MODEL.pull_off)
    np.testing.assert_allclose(out, twin, rtol=1e-12, atol=1e-15 * f0)
    # the grid points reproduce the direct law of the rule; the plateau below h0, zero above h_cut
    direct = forces.dlvo_force_np(h, *dl)
    x = (h - h0) * ntab / (MODEL.h_cut - h0)
    on_grid = (h >= h0) & (h <= MODEL.h_cut) & np.isclose(x, np.round(x), rtol=0, atol=1e-9)
    assert on_grid.sum() >= ntab
    np.testing.assert_allclose(out[on_grid], direct[on_grid], rtol=1e-9, atol=1e-15 * f0)
    assert np.all(out[h <= h0] == direct[h <= h0])
    assert np.all(out[h >= MODEL.h_cut] == 0)
    # documented error: (3/4) ((h_cut - h0) / (n a_c))^2 relative near contact
    bound = 0.75 * ((MODEL.h_cut - h0) / (ntab * MODEL.a_c)) ** 2
    err = np.abs(out - direct)
    assert np.max(err) <= 1.02 * bound * f0
    near = (h >= 0) & (h < MODEL.h_on)
    assert np.max(err[near] / np.abs(direct[near])) <= 1.02 * bound
    # and the bound is not loose by more than 2x near the start of the table
    hh = h0 + (np.arange(ntab // 8) + 0.5) * (MODEL.h_cut - h0) / ntab
    o2 = dlvo_tab_ti(hh, fld, ntab, h0)
    rel = np.abs(o2 - forces.dlvo_force_np(hh, *dl)) / f0
    assert rel.max() >= 0.5 * bound


@pytest.mark.parametrize("bound", ["contact", "net"])
def test_friction_normal_force_ti_equals_numpy(bound):
    fc = RNG.uniform(-0.2, 2.0, 3000) * MODEL.pull_off
    fd = -RNG.uniform(0.0, 1.0, 3000) * MODEL.pull_off
    out = np.zeros_like(fc)
    _bound_k(fc, fd, out, bound)
    ref = forces.friction_normal_force_np(fc, fd, bound)
    np.testing.assert_array_equal(out, ref)
    np.testing.assert_array_equal(ref, fc + fd if bound == "net" else fc)
    with pytest.raises(ValueError, match="bound = 'total'"):
        forces.friction_normal_force_np(fc, fd, "total")


@pytest.mark.parametrize("mu", [0.5, 10.0])
@pytest.mark.parametrize("bound", ["contact", "net"])
def test_sliding_threshold_of_an_adhesive_pair(bound, mu):
    """A tangential load T on an adhesive contact under an external normal load N (N >= 0): the
    contact spring carries F0 + N (it balances the DLVO pull -F0 and N). It slides once
    T > mu (F0 + N) with the "contact" bound, once T > mu N with "net" (at any T > 0 for N = 0)."""
    md = MODEL
    f0 = md.pull_off
    f_dlvo = float(forces.dlvo_force_np(-md.delta0, *DL))
    assert f_dlvo == -f0
    for load in (0.0, 0.5 * f0, 3.0 * f0):
        fc = md.kn * (md.delta0 + load / md.kn)  # spring force at the loaded equilibrium overlap
        assert fc == pytest.approx(f0 + load, rel=1e-12)
        f = float(forces.friction_normal_force_np(fc, f_dlvo, bound))
        threshold = mu * (f0 + load if bound == "contact" else load)
        assert f * mu == pytest.approx(threshold, rel=1e-12, abs=1e-30)
        tangential = np.linspace(0.0, 2.0, 401) * mu * (f0 + load)
        ft, _ = forces.tangential_force_np(tangential / md.ks, 0.0, md.dt, f, md.ks, md.cs, mu)
        slides = np.abs(ft) < tangential * (1 - 1e-12)
        assert np.all(slides == (tangential > threshold * (1 + 1e-12)))
        np.testing.assert_allclose(np.abs(ft[slides]), threshold, rtol=1e-12)
        if bound == "net" and load == 0.0:
            assert np.all(ft == 0)  # no friction at zero net normal load


def test_normal_contact_ti_equals_numpy():
    ov = RNG.uniform(0, 0.3 * R, 3000)
    vn = RNG.normal(0, 1e-3, 3000)
    out = np.zeros_like(ov)
    _normal_k(ov, vn, out, MODEL.kn, MODEL.cn)
    ref = forces.normal_contact_force_np(ov, vn, MODEL.kn, MODEL.cn)
    np.testing.assert_allclose(out, ref, rtol=1e-14, atol=1e-28)
    np.testing.assert_allclose(ref, MODEL.kn * ov - MODEL.cn * vn, rtol=1e-15)
    # approaching (vn < 0) adds repulsion
    assert float(forces.normal_contact_force_np(0.0, -1.0, 1.0, 2.0)) == 2.0


@pytest.mark.parametrize("mu", [0.5, 10.0])
def test_tangential_ti_equals_numpy_and_coulomb(mu):
    n = 4000
    ks, cs, dt = MODEL.ks, MODEL.cs, MODEL.dt
    fn = RNG.uniform(-0.2, 1.0, n) * MODEL.pull_off
    xi = RNG.normal(0, 1, n) * mu * np.abs(fn) / ks
    vt = RNG.normal(0, 1, n) * 1e-3
    ft = np.zeros(n)
    xo = np.zeros(n)
    _tang_k(xi, vt, fn, ft, xo, dt, ks, cs, mu)
    ft_np, xo_np = forces.tangential_force_np(xi, vt, dt, fn, ks, cs, mu)
    np.testing.assert_allclose(ft, ft_np, rtol=1e-12, atol=1e-27)
    np.testing.assert_allclose(xo, xo_np, rtol=1e-12, atol=1e-24)
    bound = mu * np.maximum(fn, 0)
    trial = ks * (xi + vt * dt) + cs * vt
    stick = np.abs(trial) <= bound
    slide = ~stick
    assert stick.sum() > n // 10 and slide.sum() > n // 10
    # sticks below mu f_n: the spring-dashpot force and the advanced stretch
    np.testing.assert_allclose(ft_np[stick], trial[stick], rtol=1e-14)
    np.testing.assert_allclose(xo_np[stick], (xi + vt * dt)[stick], rtol=1e-14)
    # slides at mu f_n with the sign of the trial force; spring reset so ks xi + cs vt = bound
    np.testing.assert_allclose(np.abs(ft_np[slide]), bound[slide], rtol=1e-14)
    assert np.all(np.sign(ft_np[slide & (bound > 0)]) == np.sign(trial[slide & (bound > 0)]))
    np.testing.assert_allclose(ks * xo_np[slide] + cs * vt[slide], ft_np[slide], rtol=1e-9,
                               atol=1e-12 * MODEL.pull_off)
    assert np.all(np.abs(ft_np) <= bound * (1 + 1e-15))
    # tension (fn <= 0): no tangential force at all
    assert np.all(ft_np[fn <= 0] == 0)


def test_tangential_stick_slip_sequence():
    """Loading a contact at constant slip rate: linear until mu f_n, then flat at mu f_n."""
    ks, cs, dt, fn = 0.1, 0.0, 1e-9, 1e-11
    for mu in (0.5, 10.0):
        xi, fts = 0.0, []
        for _ in range(2000):
            ft, xi = forces.tangential_force_np(xi, 1e-1 * mu, dt, fn, ks, cs, mu)
            fts.append(float(ft))
        fts = np.array(fts)
        k_stick = np.flatnonzero(fts >= mu * fn)[0]
        np.testing.assert_allclose(fts[:k_stick], ks * 1e-1 * mu * dt * np.arange(1, k_stick + 1),
                                   rtol=1e-12)
        assert np.all(fts[k_stick:] == mu * fn)
        # reversing the slip unloads elastically from the bound (spring was reset to it)
        ft, _ = forces.tangential_force_np(xi, -1e-3, dt, fn, ks, cs, mu)
        assert float(ft) == pytest.approx(mu * fn - ks * 1e-3 * dt, rel=1e-12)


def test_servo_rate_ti_equals_numpy():
    p_ext, gain, rmax = 3.3e-3, 0.5, 1e3
    s = np.concatenate([RNG.uniform(-3 * p_ext, 5 * p_ext, 3000), [p_ext, 0.0, -1e3, 1e3]])
    out = np.zeros_like(s)
    _servo_k(s, out, p_ext, gain, rmax)
    ref = controller.servo_rate_np(s, p_ext, gain, rmax)
    np.testing.assert_allclose(out, ref, rtol=1e-14, atol=1e-14 * rmax)
    assert float(controller.servo_rate_np(p_ext, p_ext, gain, rmax)) == 0.0
    assert float(controller.servo_rate_np(0.0, p_ext, gain, rmax)) == -0.5 * rmax  # shrink
    assert float(controller.servo_rate_np(10 * p_ext, p_ext, gain, rmax)) == rmax  # capped
    assert np.all(np.abs(ref) <= rmax)


def test_rate_cap_and_pressure_program():
    assert controller.rate_cap(4.0, 1.0, 1e-3) == pytest.approx(2e-3)
    with pytest.raises(ValueError):
        controller.rate_cap(0.0, 1.0, 1e-3)
    cfg = config.Config()
    ps = program.pressure_program(cfg, MODEL.pull_off)
    np.testing.assert_allclose(ps, np.array(cfg.loading.P_star) * MODEL.pull_off / (2 * R))
    with pytest.raises(ValueError, match="P_star"):
        program.pressure_program(cfg, 0.0)
