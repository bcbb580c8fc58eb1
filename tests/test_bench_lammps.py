"""The LAMMPS side of the benchmark: its inputs hold our scene and force laws, and (where `lmp` is
installed) LAMMPS sees the same pressure as our engine for the same state."""

import shutil

import numpy as np
import pytest

import _eq1 as eq1
from taichi_dem.tools import bench_lammps
from taichi_dem.tools.scenes import bench_config, relaxed_scene
from taichi_dem import config
from taichi_dem.engine import model
from taichi_dem.state import State

CFG = config.Config()
MD = model.build_model(CFG)
R = MD.radius


def _state(n=30, seed=2):
    rng = np.random.default_rng(seed)
    box = np.array([40 * R, 30 * R])
    return State(position=rng.random((n, 2)) * box, velocity=rng.normal(0, 1e-4, (n, 2)),
                 angular_velocity=rng.normal(0, 1e4, n), box=box, rate=np.zeros(2))


def _section(lines, title, n):
    k = lines.index(title) + 2
    return np.array([[float(v) for v in line.split()] for line in lines[k:k + n]])


def test_inputs_hold_the_scene_and_the_laws(tmp_path):
    st = _state()
    bench_lammps.write_inputs(tmp_path, st, MD, steps=10, warmup=0)
    lines = (tmp_path / "scene.data").read_text().splitlines()
    atoms = _section(lines, "Atoms # sphere", 30)
    vel = _section(lines, "Velocities", 30)
    assert np.array_equal(atoms[:, 4:6], st.position)  # exact (repr round trip)
    assert np.all(atoms[:, 2] == 2 * R) and np.all(atoms[:, 6] == 0)
    assert np.array_equal(vel[:, 1:3], st.velocity) and np.array_equal(vel[:, 6], st.angular_velocity)
    assert f"0 {float(st.box[0])!r} xlo xhi" in lines
    # the table: the capped, switched DLVO force in centre distance, R .. 2R + h_cut
    tab = (tmp_path / "dlvo.table").read_text().splitlines()
    head = tab[tab.index("DLVO") + 1].split()
    samples = int(head[1])
    rows = np.array([[float(v) for v in line.split()] for line in tab[-samples:]])
    r, energy, force = rows[:, 1], rows[:, 2], rows[:, 3]
    assert r[0] == R and r[-1] == pytest.approx(2 * R + MD.h_cut, rel=1e-15)
    assert np.allclose(np.diff(r), MD.h_cut / MD.dlvo_table, rtol=1e-9)  # our table's spacing
    # eq. 1 from the Table 1 parameters (tests/_eq1.py), not the writer's own force law
    np.testing.assert_allclose(force, eq1.force(r - 2 * R, CFG.physics), rtol=1e-12,
                               atol=1e-15 * MD.pull_off)
    assert np.all(force[r <= 2 * R] == force[0])  # the cap below contact
    # the energy column is the work of that force out to the cutoff (adaptive quadrature of
    # eq. 1; the writer's trapezoid rule on the table spacing is measured 4.5e-5 off near contact)
    pick = np.linspace(0, samples - 1, 40).astype(int)
    want = np.array([eq1.energy(h, CFG.physics) for h in r[pick] - 2 * R])
    np.testing.assert_allclose(energy[pick], want, rtol=1e-4, atol=1e-9 * MD.adhesion_energy)
    # the Hookean model: Kn, Kt, gamma = c / m_eff with m_eff = m / 2, mu, dampflag 1
    text = (tmp_path / "in.bench").read_text()
    m_eff = MD.mass / 2
    assert (f"gran/hooke/history {MD.kn!r} {MD.ks!r} {MD.cn / m_eff!r} {MD.cs / m_eff!r} "
            f"{MD.mu!r} 1 table linear {samples}") in text
    assert f"set type 1 mass {MD.mass!r}" in text and f"timestep {MD.dt!r}" in text
    assert "nve/sphere disc" in text and "enforce2d" in text


@pytest.mark.skipif(shutil.which("lmp") is None, reason="LAMMPS (lmp) not installed")
def test_lammps_sees_the_same_forces(tmp_path):
    """The relaxed bench scene (small) without its tangential history, box still: the starting
    pressure (kinetic + virial) in LAMMPS equals ours to 1e-4 (LAMMPS resamples the table in r^2
    with splines) and every disc's total force agrees to 1e-5 F0."""
    state = relaxed_scene(n=400, relax=3000).state()
    sim = bench_lammps.reference_forces(state, bench_config(400, "cpu", 1, "auto"))
    assert len(sim.state().history_pairs) == 0 and np.all(sim.state().rate == 0)
    bench_lammps.write_inputs(tmp_path, state, sim.model, steps=5, warmup=0)
    res = bench_lammps.run_lammps(tmp_path, ranks=1)
    assert res["n"] == 400 and res["steps"] == 5
    assert res["pressure_at_start"] == pytest.approx(sim.pressure(), rel=1e-4)
    ours = sim.disc_forces()
    diff = np.linalg.norm(res["forces_at_start"] - ours, axis=1) / MD.pull_off
    assert diff.max() < 1e-5
    assert np.sqrt(np.mean(np.sum(ours**2, 1))) / MD.pull_off > 1e-3  # forces that can disagree


@pytest.mark.skipif(shutil.which("lmp") is None, reason="LAMMPS (lmp) not installed")
def test_bench_rows_on_one_and_two_ranks():
    state = relaxed_scene(n=400, relax=1000).state()
    rows = bench_lammps.bench_lammps(state, ranks=(1, 2), steps=20, warmup=5)
    assert [r["ranks"] for r in rows] == [1, 2]  # LAMMPS itself says how many procs ran
    for r in rows:
        assert r["n"] == 400 and r["steps"] == 20 and r["particle_steps_per_s"] > 0
        assert r["pressure_lammps"] == pytest.approx(r["pressure_taichi_dem"], rel=1e-4)
        assert r["force_diff_max"] < 1e-5 and r["force_rms"] > 1e-3
