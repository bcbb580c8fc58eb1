"""`taichi-dem export`: frame selection, unit systems, the command line, and bad input (a clear
error, nothing written, old outputs untouched)."""

from __future__ import annotations

import math

import gsd.hoomd
import h5py
import numpy as np
import pytest

import _export_run as R
from taichi_dem import cli
from taichi_dem.export import ExportError, export_run, gsd as gsd_export
from taichi_dem.export.units import unit_system


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "run.h5"
    return path, R.make_run(path)


def _snapshots(out):
    with gsd.hoomd.open(out, "r") as traj:
        return [int(f.log["snapshot"][0]) for f in traj]


@pytest.mark.parametrize("spec, want", [("load-steps", [1, 3]), ("all", [0, 1, 2, 3, 4]),
                                        ("4,0,-2", [4, 0, 3]), (" -1 ", [4])])
def test_frame_selection(run, tmp_path, spec, want):
    out = tmp_path / "a.gsd"
    assert export_run(run[0], "gsd", out, frames=spec).snapshots == want
    assert _snapshots(out) == want


@pytest.mark.parametrize("spec, message", [
    ("5", "snapshot 5 does not exist, .* has 5 complete snapshots"),
    ("-6", "snapshot -6 does not exist"),
    ("1,x", "'x' is not a snapshot index; expected load-steps | all | a comma-separated list"),
    ("1,-4", "snapshot 1 is listed twice"),
    ("", "'' is not a snapshot index"),
])
def test_bad_frames_write_nothing(run, tmp_path, spec, message):
    with pytest.raises(ExportError, match=message):
        export_run(run[0], "gsd", tmp_path / "a.gsd", frames=spec)
    assert list(tmp_path.iterdir()) == []


def test_load_steps_of_a_run_without_any(tmp_path):
    from taichi_dem.config import from_dict
    from taichi_dem.protocol.table import CONTROLLER_NAMES, LOAD_STEP_COLUMNS
    from taichi_dem.state import Contacts, ControllerState, State
    from taichi_dem.storage.snapshot import Snapshot
    from taichi_dem.storage.writer import RunWriter

    cfg = from_dict({"system": {"n": 2}})
    path = tmp_path / "young.h5"
    with RunWriter(path, cfg.to_dict(), cfg.to_toml(), 2, CONTROLLER_NAMES, LOAD_STEP_COLUMNS) as w:
        w.write_snapshot(Snapshot(State([[1e-8, 1e-8], [3e-8, 1e-8]], np.zeros((2, 2)), np.zeros(2),
                                        [1e-7, 1e-7], np.zeros(2)), Contacts([], [], [], []),
                                  controller=ControllerState().as_dict()))
    with pytest.raises(ExportError, match="no load step recorded yet .* use --frames all"):
        export_run(path, "xyz", tmp_path / "a.xyz")
    assert export_run(path, "xyz", tmp_path / "a.xyz", frames="all").snapshots == [0]


def _pull_off_eq1() -> float:
    """F0 = -F(h = 0) of eq. 1 with the config defaults (docs/physics.md): A R / (12 a_c^2)
    - 2 pi R sigma^2 / (kappa eps) exp(-kappa a_c)."""
    A, R_, sigma, eps, debye, a_c = 2.0e-20, 5.0e-9, 0.01, 80 * 8.85e-12, 0.304e-9, 0.5e-9
    return A * R_ / (12 * a_c**2) - 2 * math.pi * R_ * sigma**2 * debye / eps * math.exp(-a_c / debye)


def test_unit_systems(run, tmp_path):
    path, written = run
    w = written[1]
    f0 = _pull_off_eq1()
    assert f0 == pytest.approx(3.31e-11, rel=2e-3)  # README: F0 = 3.31e-11 N
    tau = math.sqrt(R.MASS * R.RADIUS / f0)
    for units, length, time, mass in (("si", 1.0, 1.0, 1.0), ("nm", 1e-9, 1e-9, 1e-21),
                                      ("radius", R.RADIUS, tau, R.MASS)):
        out = tmp_path / f"{units}.gsd"
        res = export_run(path, "gsd", out, frames="1", units=units)
        force = mass * length / time**2
        assert res.units.force == pytest.approx(force, rel=1e-12)
        with gsd.hoomd.open(out, "r") as traj:
            fr = traj[0]
        np.testing.assert_allclose(fr.configuration.box[:2], w["box"] / length, rtol=1e-7)
        np.testing.assert_allclose(fr.particles.diameter, 2 * R.RADIUS / length, rtol=1e-7)
        np.testing.assert_allclose(fr.particles.mass, R.MASS / mass, rtol=1e-7)
        np.testing.assert_allclose(fr.particles.velocity[:, :2], w["velocity"] * time / length,
                                   rtol=1e-6, atol=1e-30)
        np.testing.assert_allclose(fr.log["bonds/normal_force"], w["normal_force"] / force, rtol=1e-6)
        assert fr.log["time"][0] == pytest.approx(w["time"] / time, rel=1e-12)
        assert fr.log["p_ext"][0] == pytest.approx(R.P_EXT[0] * length / force, rel=1e-12)
    np.testing.assert_array_equal(fr.particles.diameter, np.float32(2.0))  # radius units: 2R = 2
    np.testing.assert_array_equal(fr.particles.mass, np.float32(1.0))


def test_radius_units_need_dlvo(tmp_path):
    path = tmp_path / "dry.h5"
    R.make_run(path, with_cells=False, physics={"dlvo": False})
    with pytest.raises(ValueError, match="--units radius: needs the DLVO pull-off force F0 > 0"):
        export_run(path, "gsd", tmp_path / "a.gsd", units="radius")
    with pytest.raises(ValueError, match="unknown unit system"):
        unit_system("furlong", 1.0, 1.0, 1.0)


def test_float32_centring_keeps_hoomd_box():
    L = 99.5
    x = np.array([0.0, L / 2, L * (1 - 1e-12), np.nextafter(L, 0), 10.0])
    c = gsd_export.centred_float32(x, L)
    half = np.float32(L) / 2
    assert c.dtype == np.float32 and np.all(c >= -half) and np.all(c < half)
    np.testing.assert_array_equal(c, np.float32([-L / 2, 0.0, -L / 2, -L / 2, 10.0 - L / 2]))


def test_bad_input_clear_errors_and_nothing_written(run, tmp_path):
    path, _ = run
    (tmp_path / "keep.gsd").write_bytes(b"old")
    before = sorted(tmp_path.iterdir())
    cases = [
        (dict(format="pdb", out=tmp_path / "a.pdb"), ExportError,
         "--format 'pdb': unknown format, expected one of gsd, xyz, vtu, lammps"),
        (dict(format="gsd", out=tmp_path / "a.gsd", units="mm"), ExportError,
         "--units 'mm': unknown unit system, expected one of si, nm, radius"),
        (dict(format="gsd", out=tmp_path / "missing" / "a.gsd"), FileNotFoundError,
         "directory .*missing does not exist"),
        (dict(format="gsd", out=tmp_path / "a.xyz"), ExportError, "expected a name ending in .gsd"),
        (dict(format="vtu", out=tmp_path / "a.vtu"), ExportError, "ending in .pvd"),
        (dict(format="xyz", out=tmp_path), ExportError, "is a directory"),
        (dict(format="lammps", out=tmp_path / "a.data"), ExportError,
         "one data file per snapshot: 2 selected, so put a \\* in --out"),
        (dict(format="gsd", out=tmp_path / "keep.gsd", frames="9"), ExportError, "snapshot 9"),
    ]
    for kw, exc, message in cases:
        with pytest.raises(exc, match=message):
            export_run(path, **kw)
        assert sorted(tmp_path.iterdir()) == before, kw
    assert (tmp_path / "keep.gsd").read_bytes() == b"old"


def test_not_a_run_file(tmp_path):
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.attrs["schema"] = "something-else"
    (tmp_path / "text.h5").write_text("not hdf5")
    with pytest.raises(ValueError, match="is not a taichi-dem run file: schema attribute is 'something-else'"):
        export_run(tmp_path / "other.h5", "gsd", tmp_path / "a.gsd")
    with pytest.raises(ValueError, match="not a readable HDF5 file"):
        export_run(tmp_path / "text.h5", "gsd", tmp_path / "a.gsd")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        export_run(tmp_path / "none.h5", "gsd", tmp_path / "a.gsd")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.h5", "text.h5"]


def test_failure_midway_leaves_old_outputs(run, tmp_path, monkeypatch):
    """An error after some frames were written: no partial file, the old outputs intact."""
    from taichi_dem.export import vtu

    path, _ = run
    out = tmp_path / "run.pvd"
    export_run(path, "vtu", out, frames="0")
    old = {p.name: p.read_bytes() for p in (tmp_path / "run").iterdir()}
    real = vtu.contacts_grid
    calls = []

    def failing(fr):
        calls.append(fr.snapshot)
        if len(calls) == 3:
            raise OSError("disk full")
        return real(fr)

    monkeypatch.setattr(vtu, "contacts_grid", failing)
    with pytest.raises(OSError, match="disk full"):
        export_run(path, "vtu", out, frames="all")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "run.pvd"]  # no temporaries
    assert {p.name: p.read_bytes() for p in (tmp_path / "run").iterdir()} == old
    monkeypatch.setattr(vtu, "contacts_grid", real)
    export_run(path, "vtu", out, frames="all")  # replaces the folder as a whole
    assert len(list((tmp_path / "run").iterdir())) == 5 * 2 + 2


def test_vtu_refuses_to_replace_a_foreign_folder(run, tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "notes.txt").write_text("mine")
    with pytest.raises(ExportError, match="holds other files than .vtu \\(notes.txt\\)"):
        export_run(run[0], "vtu", tmp_path / "run.pvd")
    assert (tmp_path / "run" / "notes.txt").read_text() == "mine"


def test_vtu_stale_cells_file_is_refused(run, tmp_path):
    import shutil

    path = tmp_path / "run.h5"
    shutil.copy(run[0], path)
    shutil.copy(run[0].with_name("run.cells.h5"), tmp_path / "run.cells.h5")
    with h5py.File(tmp_path / "run.cells.h5", "r+") as f:  # disc ids of another packing
        members = f["steps/step_0000/members"]
        members[...] = (members[...] + 1) % 97
    with pytest.raises(ExportError, match="is not a contact of that snapshot .*stale cells file"):
        export_run(path, "vtu", tmp_path / "out.pvd", frames="1")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.cells.h5", "run.h5"]


def test_vtu_without_cells_file_says_so(tmp_path):
    path = tmp_path / "run.h5"
    R.make_run(path, with_cells=False)
    res = export_run(path, "vtu", tmp_path / "run.pvd")
    assert len(res.notes) == 1 and "granular cells not exported" in res.notes[0]
    assert not any(p.name.startswith("cells_") for p in (tmp_path / "run").iterdir())


def test_cli(run, tmp_path, capsys):
    path, _ = run
    assert cli.main(["export", str(path), "--format", "gsd", "--out", str(tmp_path / "a.gsd"),
                     "--frames", "all", "--units", "radius"]) == 0
    out = capsys.readouterr().out
    assert "wrote 5 snapshot(s)" in out and "units radius" in out and str(tmp_path / "a.gsd") in out
    assert cli.main(["export", str(path), "--format", "lammps", "--out",
                     str(tmp_path / "s.data"), "--frames", "-1"]) == 0
    assert (tmp_path / "s.data").exists() and (tmp_path / "s.data.contacts").exists()
    assert cli.main(["export", str(path), "--format", "vtk", "--out", str(tmp_path / "b.vtk")]) == 2
    err = capsys.readouterr().err
    assert "taichi-dem export: error: --format 'vtk': unknown format" in err
    assert not (tmp_path / "b.vtk").exists()
