"""The oedometer protocol (tracker issues 3 and 12): servo accuracy, equilibrium detector,
load-step table (static check included), live reading, bitwise resume after SIGKILL (also between
a load-step snapshot and its row), the hold test leaving the trajectory unchanged, output/file
errors, and a rendered run (more in
tests/test_protocol_more.py).

Small scenes (N = 100) so the whole file runs in a few minutes on a loaded 2-core machine.

Stress check of the load-step table: the table's stress includes the DLVO pairs that do not touch
(they carry force too), so it is recomputed by loading the stored load-step snapshot (positions,
velocities, spins, box and tangential history) into a fresh ``Simulation`` and calling
``stress_tensor()``. The run measures the row from that same reloaded state, so the two agree to
rounding. The snapshot's stored contact forces are those of the run's last step (dashpots at the
half-step velocities), so the numpy stress from the snapshot alone (where DLVO is off: sigma =
(1/A) [sum_c fn n (x) l - ft t (x) l + sum_i m v (x) v]) differs slightly (checked to 1e-4 p).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import _pair_laws as pair_laws
from taichi_dem import cli
from taichi_dem import config as config_mod
from taichi_dem.analysis.balance import unbalanced_force
from taichi_dem.analysis.union_area import void_ratio_union
from taichi_dem.engine.controller import rate_cap
from taichi_dem.protocol.hold import HoldCriteria, hold_test
from taichi_dem.protocol.program import pressure_program
from taichi_dem.engine.model import build_model
from taichi_dem.geometry import minimum_image, unit_tangent
from taichi_dem.protocol.oedometer import Oedometer
from taichi_dem.protocol.table import LOAD_STEP_COLUMNS, summary_json
from taichi_dem.storage.reader import RunReader

HERE = Path(__file__).parent
WORKER = HERE / "_protocol_worker.py"
CLI = [sys.executable, "-m", "taichi_dem.cli"]

# cohesive: DLVO on, program as P_star; starts at phi = 0.45 so compaction is short
COHESIVE = """
[system]
n = 100
packing_fraction = 0.45
seed = 3
[loading]
P_star = [0.5, 1.0]
window = 500
max_steps = 200000
[output]
snapshot_every = 2000
frame_every = 0
render = false
"""
# cohesionless: p ~ k_n 0.01 R / (2R) = 5e-4 N/m gives overlaps of ~1 % of R
DRY = """
[system]
n = 100
packing_fraction = 0.45
seed = 4
[physics]
dlvo = false
[loading]
pressure = [5e-4, 1e-3]
window = 500
max_steps = 200000
[output]
snapshot_every = 2000
frame_every = 0
render = false
"""
# an agitated cohesionless gas whose box grows past a cell boundary of the neighbour grid right
# after the start (initial box 14.9995 r_list wide, 15.01 r_list at the first snapshot): the
# resume regression of the grid cap (max_cells), see test_kill_resume_bitwise
GAS = """
[system]
n = 100
packing_fraction = 0.2885034071232759
seed = 5
initial_speed = 6e-4
[physics]
dlvo = false
[loading]
pressure = [2e-5]
window = 500
max_steps = 8000
[output]
snapshot_every = 1000
frame_every = 0
render = false
"""
# Simulations and runs are kept alive for the whole module: with objects freed and rebuilt in one
# process, Taichi template kernels were seen to fail to compile once (flaky TaichiCompilationError
# "'PairBuffer' object has no attribute '__getitem__'" in Simulation._permute), which looks like an
# id() reuse in Taichi's template-argument cache; keeping them alive avoids reused ids.
_KEEP: list = []
SCENES = {"cohesive": COHESIVE, "dry": DRY, "gas": GAS}


def _write(tmp: Path, name: str, text: str) -> Path:
    tmp.mkdir(parents=True, exist_ok=True)
    p = tmp / f"{name}.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """{name: (config path, Config)}."""
    d = tmp_path_factory.mktemp("configs")
    return {k: (p := _write(d, k, v), config_mod.load(p)) for k, v in SCENES.items()}


@pytest.fixture(scope="module")
def reference(scenes, tmp_path_factory):
    """Uninterrupted runs, computed once: {name: out dir}. Each in a process of its own that
    exits normally, so Taichi writes its compiled kernels to the offline cache, where the killed
    runs of test_kill_resume_bitwise (which never write theirs) find them; an in-process run would
    write them only when the test worker exits."""
    done = {}

    def get(name):
        if name not in done:
            out = tmp_path_factory.mktemp(f"ref_{name}") / "run"
            cfg_path, _ = scenes[name]
            res = subprocess.run(CLI + ["run", str(cfg_path), "--out", str(out), "--quiet",
                                        "--no-render"],
                                 capture_output=True, text=True, timeout=600)
            assert res.returncode == 0, res.stderr[-3000:]
            done[name] = out
        return done[name]

    return get


def _table(out) -> dict:
    with RunReader(Path(out) / "run.h5") as r:
        return r.load_steps()


def _fresh_sim(cfg, snap):
    """A new Simulation holding a stored snapshot (with tangential history and box rate)."""
    from taichi_dem.engine.simulation import Simulation

    st = snap.state
    sim = Simulation(cfg, st.position, st.box, st.velocity, st.angular_velocity)
    sim.set_state(st)
    _KEEP.append(sim)
    return sim


def _numpy_pressure(model, st) -> float:
    """p = tr(sigma) / 2 (N/m) of a State: pair forces (tests/_pair_laws.py, with the stored
    tangential stretch) and the kinetic part, in numpy."""
    pairs, disp = st.history_pairs, st.history_displacement
    d = minimum_image(st.position[pairs[:, 1]] - st.position[pairs[:, 0]], st.box)
    xi = np.einsum("ij,ij->i", disp, unit_tangent(d)) if len(pairs) else []
    stretch = {(int(i), int(j)): float(x) for (i, j), x in zip(pairs, xi)}
    rows = pair_laws.pair_forces(model, st.position, st.velocity, st.angular_velocity, st.box,
                                 stretch=stretch)
    virial = -sum(f @ d for i, j, d, fn, ft, f in rows)  # tr of -f (x) l
    kinetic = model.mass * np.sum(st.velocity**2)
    return 0.5 * (virial + kinetic) / (st.box[0] * st.box[1])


# ---------------------------------------------------------------------------------- controller
@pytest.mark.parametrize("name", ["cohesive", "dry"])
def test_controller_reaches_and_holds_p_ext(name, scenes, reference):
    _, cfg = scenes[name]
    model = build_model(cfg)
    program = pressure_program(cfg, model.pull_off)
    t = _table(reference(name))
    tol = cfg.loading.pressure_tol
    assert len(t["index"]) == len(program)
    assert np.array_equal(t["p_ext"], program)
    assert np.all(t["equilibrated"] == 1), t["steps"]
    # the pressure of each stored load-step state from the numpy pair laws (not the table's p,
    # the detector's own measurement): within the tolerance, plus the 1e-4 p of forces taken at
    # the full-step velocities (module docstring)
    with RunReader(reference(name) / "run.h5") as r:
        p_np = np.array([_numpy_pressure(model, r.load_step_snapshot(i).state)
                         for i in range(len(program))])
    err = np.abs(p_np - t["p_ext"]) / t["p_ext"]
    print(f"{name}: |p - p_ext| / p_ext at the load steps = {err}")
    assert np.all(err <= tol + 1e-4)
    if name == "dry":  # the chosen pressure gives overlaps of a few % of R: the largest one is
        # an extreme value of the packing, 0.043-0.053 R at the second step over seeds 4-6
        assert np.all((t["max_overlap_over_R"] > 0.002) & (t["max_overlap_over_R"] < 0.08))
        assert np.all(np.isnan(t["P_star"]))
    else:
        assert np.allclose(t["P_star"], cfg.loading.P_star, rtol=1e-12)
    # holds: continue the last load step from its snapshot with the servo on for 4 windows
    with RunReader(reference(name) / "run.h5") as r:
        snap = r.load_step_snapshot(len(program) - 1)
    sim = _fresh_sim(cfg, snap)
    pe = program[-1]
    sim.set_servo(pe, rate_cap(pe, model.mass, cfg.controller.max_inertial_number))
    worst = 0.0
    for _ in range(4 * cfg.loading.window // 50):
        sim.run(50)
        worst = max(worst, abs(sim.pressure() - pe) / pe)
    print(f"{name}: worst |p - p_ext| / p_ext over {4 * cfg.loading.window} further steps = {worst:.2e}")
    assert worst <= tol
    assert sim.calm >= cfg.loading.window  # still calm


# ---------------------------------------------------------------------------------- detector
def test_detector_rejects_a_moving_state(scenes, reference):
    """Large random velocities on an equilibrated sample: calm stays 0 while it moves."""
    _, cfg = scenes["cohesive"]
    model = build_model(cfg)
    ld = cfg.loading
    with RunReader(reference("cohesive") / "run.h5") as r:
        snap = r.load_step_snapshot(0)
    pe = pressure_program(cfg, model.pull_off)[0]
    rng = np.random.default_rng(0)
    # kinetic energy per disc ~ 1e4 kinetic_tol E: far above the criterion, far below blow-up
    v = np.sqrt(2 * 1e4 * ld.kinetic_tol * model.energy_scale / model.mass)
    snap.state.velocity = rng.normal(0, v / np.sqrt(2), snap.state.velocity.shape)
    sim = _fresh_sim(cfg, snap)
    sim.set_servo(pe, rate_cap(pe, model.mass, cfg.controller.max_inertial_number))
    moving = 0
    for _ in range(ld.window // cfg.controller.interval):
        assert sim.run(cfg.controller.interval, stop_when_calm=True) == cfg.controller.interval
        st = sim.state(history=False)  # kinetic energy from the state, in numpy
        ke = 0.5 * (model.mass * np.sum(st.velocity**2) + model.inertia * np.sum(st.angular_velocity**2))
        if ke > 1.001 * ld.kinetic_tol * model.energy_scale * sim.n:
            moving += 1
            assert sim.calm == 0
    assert moving >= 10
    # and run(stop_when_calm=True) does not stop within a window
    assert sim.run(ld.window, stop_when_calm=True) == ld.window

    # a sample at rest far from p_ext (servo to 10 p_ext): never calm within two windows
    snap.state.velocity = np.zeros_like(snap.state.velocity)
    sim = _fresh_sim(cfg, snap)
    sim.set_servo(10 * pe, rate_cap(10 * pe, model.mass, cfg.controller.max_inertial_number))
    assert sim.run(2 * ld.window, stop_when_calm=True) == 2 * ld.window
    assert sim.calm == 0


def test_too_small_max_steps_is_recorded_not_equilibrated(scenes, tmp_path):
    _, cfg = scenes["cohesive"]
    cfg = cfg.replace(loading={"max_steps": 300}, output={"snapshot_every": 100})
    job = Oedometer(cfg, tmp_path, quiet=True, render=False)
    _KEEP.append(job)
    rows = job.run()
    t = _table(tmp_path)
    assert [r["equilibrated"] for r in rows] == [0, 0]
    assert np.array_equal(t["equilibrated"], [0, 0])
    assert np.array_equal(t["steps"], [300, 300])
    with RunReader(tmp_path / "run.h5") as r:
        assert r.snapshot(-1).step == 600
        assert r.n_snapshots == 6 + 2  # 3 periodic + 1 load-step snapshot per load step
    assert "NOT equilibrated within max_steps = 300" in (tmp_path / "log.txt").read_text()


# ---------------------------------------------------------------------------------- table
def _prune_np(pairs: np.ndarray, n: int) -> np.ndarray:
    """Remove discs with < 2 contacts until none is left (independent of cells.prune)."""
    alive = np.ones(n, bool)
    keep = np.ones(len(pairs), bool)
    while True:
        deg = np.bincount(pairs[keep].ravel(), minlength=n)
        dead = alive & (deg < 2)
        if not dead.any():
            return keep
        alive &= ~dead
        keep &= alive[pairs[:, 0]] & alive[pairs[:, 1]]


@pytest.mark.parametrize("name", ["cohesive", "dry"])
def test_load_step_table_matches_its_snapshot(name, scenes, reference):
    _, cfg = scenes[name]
    model = build_model(cfg)
    R = cfg.physics.radius
    t = _table(reference(name))
    with RunReader(reference(name) / "run.h5") as r:
        for i in range(len(t["index"])):
            snap = r.load_step_snapshot(i)
            assert snap.kind == "load_step" and snap.load_step == i
            assert r.snapshot(int(t["snapshot"][i])).step == snap.step
            n = snap.state.position.shape[0]
            solid = n * np.pi * R**2
            assert t["e"][i] == pytest.approx((snap.state.box[0] * snap.state.box[1] - solid) / solid, rel=1e-12)
            # contacts: the stored branch vectors are the minimum-image ones, all touching
            pairs = snap.contacts.pairs
            d = snap.state.position[pairs[:, 1]] - snap.state.position[pairs[:, 0]]
            d -= snap.state.box * np.round(d / snap.state.box)
            assert np.allclose(d, snap.contacts.branch, rtol=0, atol=1e-12 * R)
            dist = np.sqrt((d * d).sum(1))
            assert np.all(dist < 2 * R)
            assert t["z"][i] == pytest.approx(2 * len(pairs) / n, rel=1e-12)
            keep = _prune_np(pairs, n)
            n_alive = len(np.unique(pairs[keep])) if keep.any() else 0
            assert t["rattler_fraction"][i] == pytest.approx(1 - n_alive / n, abs=1e-12)
            assert t["z_without_rattlers"][i] == pytest.approx(2 * keep.sum() / n_alive, rel=1e-12)
            assert t["max_overlap_over_R"][i] == pytest.approx((2 * R - dist.min()) / R, rel=1e-9)
            ke = 0.5 * model.mass * (snap.state.velocity**2).sum()
            if model.rotation:
                ke += 0.5 * model.inertia * (snap.state.angular_velocity**2).sum()
            assert t["kinetic_energy"][i] == pytest.approx(ke, rel=1e-9)
            # stress: a fresh Simulation from the snapshot (includes non-touching DLVO pairs)
            p = t["p"][i]
            assert p == pytest.approx(0.5 * (t["sxx"][i] + t["syy"][i]), rel=1e-14)
            sim = _fresh_sim(cfg, snap)
            sig = sim.stress_tensor()
            for key, val in (("sxx", sig[0, 0]), ("syy", sig[1, 1]), ("sxy", sig[0, 1])):
                assert abs(t[key][i] - val) <= 1e-12 * abs(p), (key, t[key][i], val)
            # void ratio of the union: the pair lenses counted once (exact if no three discs
            # share a point, else the union is larger: lenses counted twice there)
            assert t["e_union"][i] == void_ratio_union(snap.state.position, snap.state.box, R, pairs)
            lens = 2 * R**2 * np.arccos(dist / (2 * R)) - 0.5 * dist * np.sqrt(4 * R**2 - dist**2)
            area = snap.state.box[0] * snap.state.box[1]
            a_union = area / (1 + t["e_union"][i])
            assert solid - lens.sum() <= a_union * (1 + 1e-12) and a_union < solid
            assert a_union == pytest.approx(solid - lens.sum(), rel=1e-3)
            assert t["e_union"][i] > t["e"][i]
            # force balance of the snapshot state: a static packing (DEM convention ~1e-3)
            c = snap.contacts
            fb = unbalanced_force(sim.disc_forces(), pairs, np.hypot(c.normal_force, c.tangential_force))
            assert t["unbalanced_force_max"][i] == pytest.approx(fb.max, rel=1e-9)
            assert t["unbalanced_force_mean"][i] == pytest.approx(fb.mean, rel=1e-9)
            assert 0 < t["unbalanced_force_mean"][i] <= t["unbalanced_force_max"][i] < 0.05
            # the hold test found it static, within the tolerances
            ld = cfg.loading
            assert t["static"][i] == 1
            assert 0 <= t["hold_dp"][i] <= ld.hold_pressure_tol
            assert abs(t["hold_dz"][i]) <= ld.hold_z_tol
            assert 0 < t["hold_max_displacement"][i] <= ld.hold_displacement_tol
            if not cfg.physics.dlvo:  # all force is in the stored contacts: numpy sum
                nrm = d / dist[:, None]
                tan = np.stack([-nrm[:, 1], nrm[:, 0]], 1)
                f_i = -snap.contacts.normal_force[:, None] * nrm + snap.contacts.tangential_force[:, None] * tan
                s = -np.einsum("ka,kb->ab", f_i, d) + model.mass * np.einsum(
                    "ka,kb->ab", snap.state.velocity, snap.state.velocity)
                s /= snap.state.box[0] * snap.state.box[1]
                assert abs(t["sxx"][i] - s[0, 0]) <= 1e-4 * p
                assert abs(t["syy"][i] - s[1, 1]) <= 1e-4 * p
                # the tensor of the snapshot contacts is symmetric only in equilibrium
                assert abs(t["sxy"][i] - 0.5 * (s[0, 1] + s[1, 0])) <= 1e-4 * p


# ---------------------------------------------------------------------------------- live reading
# a reader process during a run: tests/test_protocol_more.py (the run pauses for it)


# ---------------------------------------------------------------------------------- resume
def _kill_point(name, reference):
    """(scene, snapshots written before the kill, run calls let through after it)."""
    if name == "cohesive-periodic":
        return "cohesive", 3, 0  # after the 3rd periodic snapshot of load step 0
    after_step0 = int(_table(reference("cohesive"))["snapshot"][0]) + 1
    if name == "cohesive-no-row":
        # in the hold test of load step 0: its snapshot is written, its row is not
        return "cohesive", after_step0, 0
    if name == "cohesive-load-step":
        # after the hold test and the row of load step 0: killed inside load step 1
        return "cohesive", after_step0, 1
    return "gas", 1, 0  # box at the snapshot has one cell more per axis than the initial box


@pytest.mark.parametrize("case", ["cohesive-periodic", "cohesive-no-row", "cohesive-load-step", "gas"])
def test_kill_resume_bitwise(case, scenes, reference, tmp_path, capsys):
    name, k, skip = _kill_point(case, reference)
    cfg_path, cfg = scenes[name]
    out = tmp_path / "killed"
    res = subprocess.run([sys.executable, str(WORKER), "killafter", str(cfg_path), str(out), str(k),
                          str(skip)], capture_output=True, text=True, timeout=300)
    assert res.returncode == -signal.SIGKILL, res.stderr
    with RunReader(out / "run.h5") as r:
        assert r.n_snapshots == k
        last = r.snapshot(-1)
        n_rows = len(r.load_steps()["index"])
    ref_t = _table(reference(name))
    assert n_rows < len(ref_t["index"])  # killed before the end
    assert last.kind == ("load_step" if case in ("cohesive-no-row", "cohesive-load-step") else "periodic")
    if last.kind == "load_step":  # the row of the last snapshot's load step: missing or written
        assert n_rows == last.load_step + (case == "cohesive-load-step")
    # new run over it refused, then resumed from the CLI
    assert cli.main(["run", str(cfg_path), "--out", str(out), "--quiet", "--no-render"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert cli.main(["run", str(cfg_path), "--out", str(out), "--resume", "--quiet",
                     "--no-render"]) == 0
    got = _table(out)
    assert set(got) == set(ref_t)
    for col in ref_t:
        if col == "wall_s":
            continue
        assert got[col].dtype == ref_t[col].dtype
        assert np.array_equal(got[col], ref_t[col], equal_nan=True), (col, got[col], ref_t[col])
    with RunReader(out / "run.h5") as a, RunReader(reference(name) / "run.h5") as b:
        assert a.n_snapshots == b.n_snapshots
        for j in range(a.n_snapshots):
            sa, sb = a.snapshot(j), b.snapshot(j)
            assert (sa.step, sa.kind, sa.load_step) == (sb.step, sb.kind, sb.load_step)
            for f in ("box", "rate", "position", "velocity", "angular_velocity", "history_pairs",
                      "history_displacement"):
                assert np.array_equal(getattr(sa.state, f), getattr(sb.state, f)), (j, f)
            for f in ("pairs", "normal_force"):
                assert np.array_equal(getattr(sa.contacts, f), getattr(sb.contacts, f)), (j, f)
        log = (out / "log.txt").read_text()
        assert "resumed from snapshot" in log
        assert ("recording it from its snapshot" in log) == (case == "cohesive-no-row")


def test_hold_test_leaves_the_trajectory_unchanged(scenes, reference, tmp_path):
    """hold_steps = 0 (no hold test) and the default: bitwise the same snapshots and the same
    values in every column but the hold test's own (and the wall time)."""
    _, cfg = scenes["cohesive"]
    assert cfg.loading.hold_steps > 0
    job = Oedometer(cfg.replace(loading={"hold_steps": 0}), tmp_path, quiet=True, render=False)
    _KEEP.append(job)
    job.run()
    got, ref = _table(tmp_path), _table(reference("cohesive"))
    hold = ("hold_dp", "hold_dz", "hold_max_displacement", "static")
    assert set(got) == set(ref) == set(LOAD_STEP_COLUMNS)
    for col in ref:
        if col not in hold + ("wall_s",):
            assert np.array_equal(got[col], ref[col]), (col, got[col], ref[col])
    assert np.all(got["static"] == -1) and np.all(ref["static"] == 1)
    for col in hold[:3]:
        assert np.all(np.isnan(got[col])) and np.all(np.isfinite(ref[col]))
    with RunReader(tmp_path / "run.h5") as a, RunReader(reference("cohesive") / "run.h5") as b:
        assert a.n_snapshots == b.n_snapshots
        for j in range(a.n_snapshots):
            sa, sb = a.snapshot(j), b.snapshot(j)
            assert (sa.step, sa.kind) == (sb.step, sb.kind)
            for f in ("position", "velocity", "angular_velocity", "box", "history_displacement"):
                assert np.array_equal(getattr(sa.state, f), getattr(sb.state, f)), (j, f)
    # summary --json: the names scripts rely on; static true, or null without a hold test
    names = {"e_union", "unbalanced_force_max", "unbalanced_force_mean", "static", "hold_dp",
             "hold_dz", "hold_max_displacement"}
    for line in summary_json(ref):
        d = json.loads(line)
        assert names <= set(d) and d["static"] is True and all(d[k] is not None for k in names)
    for line in summary_json(got):
        d = json.loads(line)
        assert d["static"] is None and d["hold_dp"] is None and d["e_union"] > d["e"]
    assert "no hold test (loading.hold_steps = 0)" in (tmp_path / "log.txt").read_text()
    assert "hold test over" in (reference("cohesive") / "log.txt").read_text()


def test_hold_test_flags_a_state_that_creeps(scenes, reference):
    """An equilibrated load step (mu = 0.5) held with friction weakened to mu = 0.1: the
    contacts slide, the packing rearranges (pressure falls, contacts form); the same
    snapshot held with its own friction is static. The instantaneous criteria of the detector
    (pressure, kinetic energy, box rate) hold at the start in both."""
    _, cfg = scenes["cohesive"]
    crit = HoldCriteria.from_config(cfg.loading)
    model = build_model(cfg)
    with RunReader(reference("cohesive") / "run.h5") as r:
        snap = r.load_step_snapshot(0)
        p_ext = float(r.load_steps()["p_ext"][0])
    res = {}
    for mu in (cfg.physics.friction, 0.1):
        sim = _fresh_sim(cfg.replace(physics={"friction": mu}), snap)
        p0 = sim.pressure()
        assert sim.kinetic_energy() <= cfg.loading.kinetic_tol * model.energy_scale * sim.n
        res[mu] = hold_test(sim, snap, p0, p_ext, crit)
    print(res)
    assert res[cfg.physics.friction]["static"] == 1
    weak = res[0.1]
    assert weak["static"] == 0
    own = res[cfg.physics.friction]
    assert weak["hold_dp"] > 4 * crit.pressure_tol  # measured 1.0 (own friction: 1.3e-3)
    assert weak["hold_max_displacement"] > 20 * own["hold_max_displacement"]  # 0.85 R (0.004 R)


# ---------------------------------------------------------------------------------- errors
@pytest.fixture()
def no_compute(monkeypatch):
    """Any Simulation built (i.e. compute started) fails the test."""
    from taichi_dem.engine import simulation

    def boom(*a, **k):
        raise AssertionError("a Simulation was built before the error")

    monkeypatch.setattr(simulation.Simulation, "__init__", boom)


def _run_rc(argv, capsys):
    rc = cli.main(argv)
    return rc, capsys.readouterr().err


def test_output_errors_before_compute(scenes, tmp_path, capsys, no_compute):
    cfg_path = str(scenes["cohesive"][0])
    # output directory not writable (a file in its place; chmod does not stop root)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc, err = _run_rc(["run", cfg_path, "--out", str(blocker / "out"), "--quiet"], capsys)
    assert rc == 2 and "not a directory" in err and "cannot write run file" in err
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            rc, err = _run_rc(["run", cfg_path, "--out", str(ro), "--quiet"], capsys)
            assert rc == 2 and "not writable" in err
        finally:
            ro.chmod(0o700)
    # existing run without --resume / --overwrite
    out = tmp_path / "existing"
    out.mkdir()
    (out / "run.h5").write_bytes(b"old run")
    rc, err = _run_rc(["run", cfg_path, "--out", str(out), "--quiet"], capsys)
    assert rc == 2 and "already exists" in err and "--resume" in err
    assert (out / "run.h5").read_bytes() == b"old run"
    # --resume with no run file
    rc, err = _run_rc(["run", cfg_path, "--out", str(tmp_path / "none"), "--resume", "--quiet"], capsys)
    assert rc == 2 and "cannot resume" in err and "does not exist" in err
    # corrupt run file on resume
    rc, err = _run_rc(["run", cfg_path, "--out", str(out), "--resume", "--quiet"], capsys)
    assert rc == 2 and "cannot read run file" in err
    assert (out / "run.h5").read_bytes() == b"old run"
    # --resume together with --overwrite
    rc, err = _run_rc(["run", cfg_path, "--out", str(out), "--resume", "--overwrite"], capsys)
    assert rc == 2 and "--resume and --overwrite exclude each other" in err
    assert (out / "run.h5").read_bytes() == b"old run"
    assert not (out / "log.txt").exists()


def test_existing_run_raises_file_exists_error(scenes, tmp_path, no_compute):
    _, cfg = scenes["cohesive"]
    (tmp_path / "run.h5").write_bytes(b"old run")
    with pytest.raises(FileExistsError):
        Oedometer(cfg, tmp_path, mode="new")


# ---------------------------------------------------------------------------------- rendered run
def test_rendered_run_writes_frames_cells_figures_report(tmp_path, capsys):
    cfg_path = _write(tmp_path, "render", COHESIVE.replace("max_steps = 200000", "max_steps = 2000")
                      .replace("snapshot_every = 2000", "snapshot_every = 1000")
                      .replace("frame_every = 0", "frame_every = 1000\nframe_size = 64")
                      .replace("render = false", "render = true"))
    out = tmp_path / "out"
    assert cli.main(["run", str(cfg_path), "--out", str(out), "--quiet"]) == 0
    frames = out / "frames"
    assert (frames / "latest.png").is_file()
    assert len(list(frames.glob("frame_*.png"))) >= 2
    assert (frames / "load_step_00.png").is_file() and (frames / "load_step_01.png").is_file()
    assert (out / "run.cells.h5").is_file()
    figs = [p for p in (out / "figures").iterdir() if p.suffix in (".png", ".pdf", ".svg")]
    assert figs
    html = (out / "report.html").read_text()
    assert len(html) > 1000 and "<html" in html.lower()
