"""Exported files opened by the tools themselves, where they are installed (skipped otherwise:
neither is in the test extra). LAMMPS: ``pip install "lammps[mpi]==2025.7.22.4.0"`` (its
``liblammps`` needs the venv's ``lib/`` on LD_LIBRARY_PATH); OVITO: ``pip install ovito``
(large; run this file with ``--noconftest`` in a venv without Taichi)."""

from __future__ import annotations

import numpy as np
import pytest

import _export_run as R
from taichi_dem.export import export_run

NM, PN = 1e-9, 1e-12


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "run.h5"
    return path, R.make_run(path, with_cells=False)


def test_lammps_reads_the_data_file_and_continues(run, tmp_path):
    lammps = pytest.importorskip("lammps")
    path, written = run
    data = tmp_path / "state.data"
    export_run(path, "lammps", data, frames="3")
    w = written[3]
    dt, steps = 0.5, 20  # ns
    lmp = lammps.lammps(cmdargs=["-screen", "none", "-log", "none"])
    try:
        lmp.commands_string(f"""
            units nano
            dimension 2
            boundary p p p
            atom_style sphere
            read_data {data}
            """)
        assert lmp.get_natoms() == len(w["position"])
        lo, hi = lmp.extract_box()[:2]
        np.testing.assert_allclose(np.subtract(hi, lo)[:2], w["box"] / NM, rtol=1e-15)

        def atoms(name):  # owned atoms (not the ghost images) in ID order
            nlocal = lmp.extract_global("nlocal")
            order = np.argsort(lmp.numpy.extract_atom("id")[:nlocal])
            return np.array(lmp.numpy.extract_atom(name)[:nlocal])[order]

        np.testing.assert_array_equal(atoms("x")[:, :2], w["position"] / NM)
        np.testing.assert_allclose(atoms("radius"), 5.0, rtol=1e-15)
        np.testing.assert_allclose(atoms("rmass"), R.MASS / 1e-21, rtol=1e-12)  # ag
        np.testing.assert_array_equal(atoms("v")[:, :2], w["velocity"])  # nm/ns = m/s
        np.testing.assert_allclose(atoms("omega")[:, 2], w["angular_velocity"] * 1e-9, rtol=1e-14)
        # continue without forces: free flight x + v t (wrapped), spins unchanged
        lmp.commands_string(f"""
            pair_style zero 10.0
            pair_coeff * *
            fix move all nve/sphere disc
            fix flat all enforce2d
            timestep {dt}
            run {steps}
            """)
        box = w["box"] / NM
        expect = np.mod(w["position"] / NM + w["velocity"] * dt * steps, box)
        d = atoms("x")[:, :2] - expect
        np.testing.assert_allclose(d - box * np.round(d / box), 0, atol=1e-9)
        np.testing.assert_allclose(atoms("omega")[:, 2], w["angular_velocity"] * 1e-9, rtol=1e-14)
    finally:
        lmp.close()


def test_ovito_imports_the_gsd(run, tmp_path):
    pytest.importorskip("ovito")
    from ovito.io import import_file

    path, written = run
    out = tmp_path / "run.gsd"
    export_run(path, "gsd", out, frames="all")
    pipeline = import_file(str(out))
    assert pipeline.source.num_frames == len(written)
    for k in (1, 3):
        w = written[k]
        data = pipeline.compute(k)
        assert data.particles.count == len(w["position"])
        np.testing.assert_allclose(data.particles["Radius"], R.RADIUS / NM, rtol=1e-7)
        assert data.cell.is2D and tuple(data.cell.pbc[:2]) == (True, True)
        np.testing.assert_allclose(np.diag(data.cell[:2, :2]), w["box"] / NM, rtol=1e-7)
        bonds = data.particles.bonds
        assert bonds.count == len(w["pairs"])
        np.testing.assert_array_equal(bonds["Topology"], w["pairs"])
        np.testing.assert_allclose(bonds["normal_force"], w["normal_force"] / PN, rtol=2e-7)
        np.testing.assert_allclose(bonds["tangential_force"], w["tangential_force"] / PN, rtol=2e-7)
        # OVITO's periodic images of the bonds: every bond as long as its contact's branch
        pos = np.asarray(data.particles["Position"], dtype=np.float64)
        top = np.asarray(bonds["Topology"])
        vec = pos[top[:, 1]] - pos[top[:, 0]] + np.asarray(bonds["Periodic Image"]) @ data.cell[:3, :3].T
        np.testing.assert_allclose(np.linalg.norm(vec, axis=1), np.hypot(*w["branch"].T) / NM,
                                   rtol=1e-5)
        assert data.attributes["Timestep"] == w["step"]
        assert data.attributes["p_ext"] == pytest.approx(R.P_EXT[w["load_step"]] / (PN / NM))
