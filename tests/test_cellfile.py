"""Cells companion file: written from a real run file (storage.writer.RunWriter), read back, JSON."""

import json

import h5py
import numpy as np
import pytest

from taichi_dem.analysis import packings as P
from taichi_dem.analysis.cells import find_cells
from taichi_dem.analysis.shape import ba_by_order, cell_ellipses
from taichi_dem.analysis.tailfit import tail_fit
from taichi_dem.cli import cells_command
from taichi_dem.geometry import minimum_image
from taichi_dem.protocol.table import LOAD_STEP_COLUMNS
from taichi_dem.state import Contacts, State
from taichi_dem.analysis.results import read_cells
from taichi_dem.pictures.figures import load_run
from taichi_dem.storage.cellfile import MissingDataError, cells_path, load_cells, write_cells_file
from taichi_dem.storage.snapshot import Snapshot
from taichi_dem.storage.writer import RunWriter


def _snap(x, box, pairs, k):
    m, n = len(pairs), len(x)
    state = State(x, np.zeros((n, 2)), np.zeros(n), box, np.zeros(2), step=k, time=0.1 * k)
    branch = minimum_image(x[pairs[:, 1]] - x[pairs[:, 0]], box)
    return Snapshot(state, Contacts(pairs, np.zeros(m), np.zeros(m), branch),
                    kind="load_step", load_step=k)


def _row(i, snap, columns=LOAD_STEP_COLUMNS):
    row = {c: 0.0 for c in columns}
    row.update(index=i, snapshot=snap, p_ext=10.0 * (i + 1), equilibrated=1, steps=10)
    return row


def _write_run(path, packings, finish=True, columns=LOAD_STEP_COLUMNS):
    n = len(packings[0][0])
    w = RunWriter(path, {"physics": {"radius": 1.0}}, "", n, [], columns)
    for k, (x, box, pairs, _) in enumerate(packings):
        w.write_snapshot(_snap(x, box, pairs, k))
        w.write_load_step(_row(k, k, columns))
    if finish:
        w.close()
    return w


def _packs():
    x, box, pairs, r = P.jammed_packing(400, seed=1)
    rng = np.random.default_rng(0)
    keep = rng.random(len(pairs)) > 0.15            # a looser second load step, same discs
    return [(x, box, pairs, r), (x, box, pairs[keep], r)]


def test_cells_command_writes_and_loads(tmp_path, capsys):
    run = tmp_path / "run.h5"
    packs = _packs()
    _write_run(run, packs)
    assert cells_command(str(run), as_json=True, out=None) == 0
    lines = [json.loads(s) for s in capsys.readouterr().out.strip().splitlines()]
    assert len(lines) == 2
    for d, (x, box, pairs, r) in zip(lines, packs):
        ref = find_cells(x, box, pairs, radius=r)
        for k in ("V", "E", "F", "euler", "non_disc_faces"):
            assert d[k] == getattr(ref, k) if k != "non_disc_faces" else d[k] == ref.summary()[k]
        assert d["z"] == pytest.approx(ref.z) and d["c_mean"] == pytest.approx(ref.c_mean)
        assert abs(d["area_residual"]) < 1e-9 * box.prod()
        assert d["aspect_ratio_mean"] == pytest.approx(ref.aspect_ratio.mean())
        # the names scripts rely on: per order class mean b/a and count of both estimators
        ell = cell_ellipses(x, box, ref.members, ref.member_offsets)
        keep = ~ref.encloses_floating
        for est, ratio in (("area_tensor", ref.aspect_ratio), ("vertex_ellipse", ell.aspect_ratio)):
            want = ba_by_order(ref.order[keep], ratio[keep])
            for k, label in enumerate(want.label):
                got = d["ba_by_order"][label]
                assert got["count"] == want.count[k]
                assert got[est] == (pytest.approx(want.mean[k], rel=1e-12) if want.count[k] else None)
        assert d["ellipse_aspect_ratio_mean"] == pytest.approx(ell.aspect_ratio[keep].mean())
        # the full CSN fit, and the same on volumes over the mean bond disc
        fit = tail_fit(ref.area_over_vg[keep]).as_dict()
        for k in ("xmin", "alpha", "alpha_err", "p_gof", "lr_exponential", "lr_lognormal",
                  "lr_truncated_power_law", "preferred"):
            assert d[f"tail_{k}"] == (fit[k] if isinstance(fit[k], str) else pytest.approx(fit[k], rel=1e-12))
        bond = np.mean(np.hypot(*minimum_image(x[pairs[:, 1]] - x[pairs[:, 0]], box).T))
        assert d["bond_length_mean"] == pytest.approx(bond, rel=1e-12)
        assert d["tail_bond_alpha"] == pytest.approx(fit["alpha"], rel=1e-9)  # a rescaled x
        assert d["tail_bond_xmin"] == pytest.approx(fit["xmin"] * (2 * r / bond) ** 2, rel=1e-12)
        assert not any(k.startswith("fit_") for k in d)  # the old fixed-x_min fit is gone
    assert lines[0]["p_ext"] == 10.0 and lines[1]["load_step"] == 1
    with h5py.File(cells_path(run)) as f:
        assert f.attrs["schema"] == "taichi-dem-cells" and f.attrs["version"] == 2
        assert f.attrs["source"] == str(run)
        assert f["summary/z"].shape == (2,)
    # the record read back from the file is the one printed (JSON floats round-trip exactly)
    assert [st.as_json() for st in read_cells(run)] == lines
    steps = load_cells(run)
    ref = find_cells(*packs[1][:3], radius=1.0)
    np.testing.assert_array_equal(steps[1]["order"], ref.order)
    np.testing.assert_allclose(steps[1]["area"], ref.area)
    assert steps[1]["members"].size == steps[1]["member_offsets"][-1]
    assert steps[0]["c_mean"] == pytest.approx(lines[0]["c_mean"])


_LIVE = """
import sys, numpy as np
sys.path.insert(0, sys.argv[2])
import test_cellfile as T
w = T._write_run(sys.argv[1], T._packs()[:1], finish=False)
print("ready", flush=True)
sys.stdin.read()       # keep the writer open until the test closes our stdin
w.close()
"""


def test_run_in_progress_and_out_option(tmp_path, capsys):
    import subprocess
    import sys
    from pathlib import Path
    run = tmp_path / "live.h5"
    proc = subprocess.Popen([sys.executable, "-c", _LIVE, str(run), str(Path(__file__).parent)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"     # one step written, writer live
        out = tmp_path / "elsewhere.cells.h5"
        assert cells_command(str(run), as_json=False, out=str(out)) == 0
        assert "1 load steps" in capsys.readouterr().out
        with h5py.File(out) as f:
            assert len(f["steps"]) == 1 and f.attrs["n_load_steps"] == 1
    finally:
        proc.stdin.close()
        proc.wait(timeout=30)


def test_missing_cells_file_names_command(tmp_path):
    run = tmp_path / "run.h5"
    with pytest.raises(MissingDataError, match=r"taichi-dem cells .*run\.h5") as e:
        load_cells(run)
    assert isinstance(e.value, FileNotFoundError)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        cells_command(str(run), as_json=False, out=None)


def test_bad_input_is_named_before_anything_is_written(tmp_path):
    run = tmp_path / "nomu.h5"
    _write_run(run, _packs()[:1], columns={c: v for c, v in LOAD_STEP_COLUMNS.items() if c != "mu"})
    with pytest.raises(ValueError, match=r"no column \['mu'\]"):
        cells_command(str(run), as_json=False, out=None)
    assert not cells_path(run).exists()
    with pytest.raises(ValueError, match=r"no column \['mu'\]"):   # the figures' reader too
        load_run(run)
    out = tmp_path / "x.cells.h5"
    with pytest.raises(ValueError, match=r"steps\[1\]: scalar names \['b'\] differ"):
        write_cells_file(out, run, 1.0, [({"a": 1}, {}), ({"b": 1}, {})])
    with pytest.raises(ValueError, match=r"steps\[0\]: scalar 'a' is \[1\] \(list\)"):
        write_cells_file(out, run, 1.0, [({"a": [1]}, {})])
    assert not out.exists()
    # a cells file whose steps are not LoadStepCells records: read_cells names the keys
    write_cells_file(cells_path(run), run, 1.0, [({"z": 4.0, "extra": 1}, {"order": np.array([3])})])
    with pytest.raises(ValueError, match=r"step 0: missing \['load_step', .*'tail_xmin', .*"
                                         r"'tail_bond_preferred'\], unexpected \['extra'\]"):
        read_cells(run)
