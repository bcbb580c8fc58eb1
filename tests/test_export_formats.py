"""Round trips of `taichi-dem export`, read back with the tools' own readers (gsd, ase, meshio),
compared with the arrays the test run file was written from (tests/_export_run.py) in the
documented units (nm, ns, ag, pN: lengths / 1e-9 m, forces / 1e-12 N, ...)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import ase.io
import gsd.hoomd
import meshio
import numpy as np
import pytest

import _export_run as R
from taichi_dem.export import export_run
from taichi_dem.storage.cellfile import load_cells

NM, NS, AG, PN = 1e-9, 1e-9, 1e-21, 1e-12  # SI per nm-system unit (units.py docstring)
F32 = np.finfo(np.float32).eps


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "run.h5"
    return path, R.make_run(path)


def _rel32(got, want):
    """got equals want rounded to float32 (relative error within one float32 ulp)."""
    want = np.asarray(want, dtype=np.float64)
    np.testing.assert_allclose(np.asarray(got, np.float64), want, rtol=F32, atol=0)


def test_gsd_round_trip(run, tmp_path):
    path, written = run
    out = tmp_path / "run.gsd"
    res = export_run(path, "gsd", out, frames="all")
    assert res.files == [out]
    with gsd.hoomd.open(out, "r") as traj:
        assert len(traj) == len(written)
        for k, (fr, w) in enumerate(zip(traj, written)):
            n, L = len(w["position"]), w["box"] / NM
            assert fr.configuration.step == w["step"] and fr.configuration.dimensions == 2
            np.testing.assert_array_equal(fr.configuration.box, np.float32([L[0], L[1], 0, 0, 0, 0]))
            assert fr.particles.N == n and fr.particles.types == ["disc"]
            pos = fr.particles.position
            assert pos.dtype == np.float32 and np.all(pos[:, 2] == 0)
            half = np.float32(L) / 2
            assert np.all(pos[:, :2] >= -half) and np.all(pos[:, :2] < half)  # HOOMD's box
            # disc 0 sits at Lx (1 - 1e-12): rounds onto +Lx/2, written at its image -Lx/2
            assert pos[0, 0] == -half[0]
            ctr = w["position"] / NM - L / 2
            np.testing.assert_allclose(pos[1:, :2], ctr[1:], rtol=0, atol=float(L.max()) * F32)
            np.testing.assert_array_equal(fr.particles.diameter, np.float32(10.0))
            _rel32(fr.particles.mass, np.full(n, R.MASS / AG))
            _rel32(fr.particles.moment_inertia[:, 2], np.full(n, R.INERTIA / (AG * NM**2)))
            assert np.all(fr.particles.moment_inertia[:, :2] == 0)
            _rel32(fr.particles.velocity[:, :2], w["velocity"] / (NM / NS))
            # HOOMD angular momentum quaternion P = 2 q x (0, I w) with q = identity
            _rel32(fr.particles.angmom[:, 3], 2 * (R.INERTIA / (AG * NM**2)) * w["angular_velocity"] * NS)
            _rel32(fr.log["particles/angular_velocity"], w["angular_velocity"] * NS)
            assert fr.bonds.N == len(w["pairs"]) and fr.bonds.types == ["contact"]
            np.testing.assert_array_equal(fr.bonds.group, w["pairs"])
            _rel32(fr.log["bonds/normal_force"], w["normal_force"] / PN)
            _rel32(fr.log["bonds/tangential_force"], w["tangential_force"] / PN)
            overlap = 2 * R.RADIUS - np.hypot(*w["branch"].T)
            np.testing.assert_allclose(fr.log["bonds/overlap"], overlap / NM, rtol=F32, atol=1e-6)
            assert fr.log["time"][0] == pytest.approx(w["time"] / NS, rel=1e-15)
            assert fr.log["snapshot"][0] == k and fr.log["load_step"][0] == w["load_step"]
            assert fr.log["is_load_step"][0] == (w["kind"] == "load_step")
            p = R.P_EXT[w["load_step"]] / (PN / NM) if w["load_step"] < 2 else math.nan
            np.testing.assert_allclose(fr.log["p_ext"][0], p, rtol=1e-15)


def test_xyz_round_trip_with_ase(run, tmp_path):
    path, written = run
    out = tmp_path / "run.xyz"
    export_run(path, "xyz", out, frames="1,3")
    atoms = ase.io.read(out, index=":")
    assert len(atoms) == 2
    for a, k in zip(atoms, (1, 3)):
        w = written[k]
        n = len(w["position"])
        assert len(a) == n and list(a.pbc) == [True, True, False]
        np.testing.assert_array_equal(a.cell.array, np.diag([*(w["box"] / NM), 0.0]))
        np.testing.assert_array_equal(a.positions[:, :2], w["position"] / NM)  # float64 exact
        assert np.all(a.positions[:, 2] == 0)
        np.testing.assert_array_equal(a.arrays["id"], np.arange(n))
        np.testing.assert_array_equal(a.arrays["radius"], 5.0)
        np.testing.assert_array_equal(a.arrays["velo"][:, :2], w["velocity"] / (NM / NS))
        np.testing.assert_allclose(a.arrays["omega"][:, 2], w["angular_velocity"] * NS, rtol=1e-14)
        # contact force: brute-force sum over the contacts, -f_n n + f_t t on i, opposite on j
        force = np.zeros((n, 2))
        for (i, j), fn, ft, b in zip(w["pairs"], w["normal_force"], w["tangential_force"], w["branch"]):
            nv = b / math.hypot(*b)
            f = -fn * nv + ft * np.array([-nv[1], nv[0]])
            force[i] += f
            force[j] -= f
        np.testing.assert_allclose(a.arrays["contact_force"][:, :2], force / PN, rtol=1e-12, atol=1e-9)
        assert a.info["step"] == w["step"] and a.info["snapshot"] == k
        assert a.info["Time"] == pytest.approx(w["time"] / NS, rel=1e-15)
        assert a.info["p_ext"] == pytest.approx(R.P_EXT[w["load_step"]] / (PN / NM), rel=1e-15)
        assert a.info["is_load_step"] == 1 and a.info["units"] == "nm"


def _shoelace(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_vtu_round_trip_with_meshio(run, tmp_path):
    path, written = run
    out = tmp_path / "run.pvd"
    res = export_run(path, "vtu", out, frames="all")
    folder = tmp_path / "run"
    assert res.files == [out, folder] and res.notes == []
    cells_file = {int(s["snapshot"]): s for s in load_cells(path)}
    for k, w in enumerate(written):
        n, m = len(w["position"]), len(w["pairs"])
        p = meshio.read(folder / f"particles_{k:06d}.vtu")
        assert len(p.points) == n and p.cells[0].type == "vertex" and len(p.cells[0].data) == n
        np.testing.assert_array_equal(p.points[:, :2], w["position"] / NM)
        np.testing.assert_array_equal(p.point_data["id"].ravel(), np.arange(n))
        np.testing.assert_array_equal(p.point_data["radius"].ravel(), 5.0)
        np.testing.assert_array_equal(p.point_data["velocity"][:, :2], w["velocity"] / (NM / NS))
        np.testing.assert_allclose(p.point_data["angular_velocity"][:, 2], w["angular_velocity"] * NS,
                                   rtol=1e-14)
        assert p.field_data["TimeValue"].ravel()[0] == pytest.approx(w["time"] / NS, rel=1e-15)

        c = meshio.read(folder / f"contacts_{k:06d}.vtu")
        assert len(c.points) == 2 * m and c.cells[0].type == "line" and len(c.cells[0].data) == m
        ends = c.points[c.cells[0].data]  # (m, 2, 3)
        np.testing.assert_array_equal(ends[:, 0, :2], w["position"][w["pairs"][:, 0]] / NM)
        length = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
        cutoff = 5e-9  # physics.dlvo_cutoff default (m)
        assert length.max() <= (2 * R.RADIUS + cutoff) / NM  # never across the box
        np.testing.assert_allclose(length, np.hypot(*w["branch"].T) / NM, rtol=1e-12)
        np.testing.assert_allclose(c.cell_data["normal_force"][0].ravel(), w["normal_force"] / PN, rtol=1e-14)
        np.testing.assert_allclose(c.cell_data["tangential_force"][0].ravel(), w["tangential_force"] / PN,
                                   rtol=1e-14)
        np.testing.assert_array_equal(c.cell_data["pair"][0], w["pairs"])

        cell_vtu = folder / f"cells_{k:06d}.vtu"
        assert cell_vtu.exists() == (w["kind"] == "load_step")
        if cell_vtu.exists():
            ref = cells_file[k]
            g = meshio.read(cell_vtu)
            polys = [g.points[row] for block in g.cells for row in block.data]
            order = np.concatenate([d.ravel() for d in g.cell_data["order"]])
            area = np.concatenate([d.ravel() for d in g.cell_data["area"]])
            # meshio groups polygons by vertex count: compare as multisets of (order, area)
            key = np.lexsort((area, order))
            rkey = np.lexsort((ref["area"], ref["order"]))
            np.testing.assert_array_equal(order[key], ref["order"][rkey])
            np.testing.assert_allclose(area[key], ref["area"][rkey] / NM**2, rtol=1e-12)
            np.testing.assert_allclose([_shoelace(q[:, :2]) for q in polys], area, rtol=1e-9)
            assert [len(q) for q in polys] == list(order)
            assert area.sum() == pytest.approx(np.prod(w["box"] / NM), rel=1e-9)  # cells tile the box

    pvd = ET.parse(out).getroot()
    sets = pvd.find("Collection").findall("DataSet")
    assert len(sets) == 5 * 2 + 2  # particles + contacts per frame, cells at the 2 load steps
    for d in sets:
        assert (tmp_path / d.get("file")).is_file()
        assert d.get("name") == ("particles", "contacts", "cells")[int(d.get("part"))]
    times = sorted({float(d.get("timestep")) for d in sets})
    np.testing.assert_allclose(times, [w["time"] / NS for w in written], rtol=1e-15)


def _read_data_file(path):
    """Strict reader of the documented data-file layout: header, Atoms # sphere, Velocities."""
    lines = path.read_text().splitlines()
    assert lines[1] == "" and lines[4] == ""
    n = int(lines[2].split()[0]) if lines[2].endswith(" atoms") else None
    assert n and lines[3] == "1 atom types"
    bounds = [tuple(map(float, ln.split()[:2])) for ln in lines[5:8]]
    assert [ln.split()[2:] for ln in lines[5:8]] == [["xlo", "xhi"], ["ylo", "yhi"], ["zlo", "zhi"]]
    assert lines[8:11] == ["", "Atoms # sphere", ""]
    atoms = np.array([ln.split() for ln in lines[11:11 + n]], dtype=float)
    assert lines[11 + n:14 + n] == ["", "Velocities", ""]
    vel = np.array([ln.split() for ln in lines[14 + n:14 + 2 * n]], dtype=float)
    assert len(lines) == 14 + 2 * n
    return bounds, atoms, vel


def test_lammps_files_layout(run, tmp_path):
    path, written = run
    res = export_run(path, "lammps", tmp_path / "state.*.data", frames="load-steps")
    assert [p.name for p in res.files] == ["state.20000.data", "state.20000.data.contacts",
                                           "state.40000.data", "state.40000.data.contacts"]
    w = written[3]
    n = len(w["position"])
    bounds, atoms, vel = _read_data_file(tmp_path / "state.40000.data")
    assert bounds == [(0, w["box"][0] / NM), (0, w["box"][1] / NM), (-5.0, 5.0)]
    np.testing.assert_array_equal(atoms[:, 0], np.arange(1, n + 1))
    np.testing.assert_array_equal(atoms[:, 1:3], [[1, 10.0]] * n)
    # LAMMPS: mass = density * (4/3) pi r^3 must be the disc mass
    np.testing.assert_allclose(atoms[:, 3] * 4 / 3 * math.pi * 5.0**3, R.MASS / AG, rtol=1e-14)
    np.testing.assert_array_equal(atoms[:, 4:6], w["position"] / NM)
    np.testing.assert_array_equal(vel[:, 1:3], w["velocity"] / (NM / NS))
    np.testing.assert_allclose(vel[:, 6], w["angular_velocity"] * NS, rtol=1e-14)
    assert np.all(atoms[:, 6] == 0) and np.all(vel[:, 3:6] == 0)

    lines = (tmp_path / "state.40000.data.contacts").read_text().splitlines()
    m = len(w["pairs"])
    assert lines[:4] == ["ITEM: TIMESTEP", "40000", "ITEM: NUMBER OF ENTRIES", str(m)]
    assert lines[4] == "ITEM: BOX BOUNDS pp pp pp" and lines[7] == "-5.0 5.0"
    assert lines[8].split()[:5] == ["ITEM:", "ENTRIES", "index", "atom1", "atom2"]
    rows = np.array([ln.split() for ln in lines[9:]], dtype=float)
    assert rows.shape == (m, 8)
    np.testing.assert_array_equal(rows[:, 1:3], w["pairs"] + 1)
    np.testing.assert_allclose(rows[:, 3], w["normal_force"] / PN, rtol=1e-14)
    np.testing.assert_array_equal(rows[:, 6:8], w["branch"] / NM)
