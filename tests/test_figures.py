"""Every figure runs headless on small run files and writes a non-empty image."""

from __future__ import annotations

import os
import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import pytest

import conftest_figures as CF
from taichi_dem.pictures import figures as F


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    p1 = CF.make_run_file(d / "mu05.h5", mu=0.5, n_steps=4, seed=0)
    p2 = CF.make_run_file(d / "mu10.h5", mu=10.0, n_steps=3, seed=3)
    return [CF.load_with_cells(p1), CF.load_with_cells(p2)]


def _nonempty_png(path):
    assert os.path.getsize(path) > 1000
    im = iio.imread(path)
    assert im.ndim == 3 and im.shape[0] > 100 and im.shape[1] > 100
    assert im[..., :3].std() > 5          # not a blank canvas


def test_run_data_labels_and_steps(runs):
    assert [r.label for r in runs] == ["μ = 0.5", "μ = 10"]
    assert runs[0].n_steps == 4 and runs[1].n_steps == 3
    assert len(runs[0].cells) == 4


@pytest.mark.parametrize("name", list(F.FIGURES))
def test_every_figure_writes_a_nonempty_image(runs, tmp_path, name):
    kw = {} if name == "fig03" else {"pdf": name in ("fig02", "fig05")}
    paths = F.FIGURES[name](runs, str(tmp_path), **kw)
    assert paths
    for p in paths:
        if p.endswith(".png"):
            _nonempty_png(p)
        else:
            assert p.endswith(".pdf") and open(p, "rb").read(5) == b"%PDF-"


def test_cell_figures_explain_missing_companion_file(tmp_path):
    p = CF.make_run_file(tmp_path / "run.h5", n_steps=2, with_cells=False)
    rd = F.load_run(p)
    if rd.cells is not None:  # a cells file exists only if with_cells; never here
        pytest.fail("unexpected cells")
    msgs = []
    out = F.make_figures([rd], str(tmp_path / "figs"), pdf=False, log=msgs.append)
    assert {"fig02", "fig03", "fig04"} <= set(out)
    assert "fig05" not in out and "fig12" not in out
    skipped = [m for m in msgs if m.startswith("fig05")]
    assert skipped
    try:
        import taichi_dem.storage.cellfile  # noqa: F401
        assert "taichi-dem cells" in skipped[0]
    except ImportError:
        assert "cell analysis not available" in skipped[0]


def test_run_in_progress_gives_figures_of_steps_done(tmp_path):
    """Cells only for the first steps (analysis lagging behind the run)."""
    p = CF.make_run_file(tmp_path / "run.h5", n_steps=3, with_cells=False)
    rd = CF.load_with_cells(p)
    rd.cells = rd.cells[:2]
    out = F.make_figures([rd], str(tmp_path / "figs"), pdf=False, which=["fig02", "fig12"])
    assert set(out) == {"fig02", "fig12"}


def test_ellipse_of_polygon_recovers_an_ellipse():
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    a, b, ang = 3.0, 1.2, 0.4
    x = np.stack([a * np.cos(t), b * np.sin(t)], 1)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    poly = x @ rot.T + [5.0, -2.0]
    c, a2, b2, ang2 = F.ellipse_of_polygon(poly)
    np.testing.assert_allclose(c, [5.0, -2.0], atol=1e-9)
    np.testing.assert_allclose([a2, b2], [a, b], rtol=1e-3)
    assert abs(np.sin(ang2 - ang)) < 1e-3
    # clockwise orientation gives the same ellipse
    np.testing.assert_allclose(F.ellipse_of_polygon(poly[::-1])[1:3], [a2, b2])
    # a square: b/a = 1, second moment of a square of side s is s^4/12 = A a^2/4 -> a = s/sqrt3
    sq = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)
    _, a3, b3, _ = F.ellipse_of_polygon(sq)
    np.testing.assert_allclose([a3, b3], [2 / np.sqrt(3)] * 2)


def test_cell_polygons_unwrap_across_the_boundary():
    box = np.array([10.0, 10.0])
    pos = np.array([[9.5, 5.0], [0.5, 5.0], [0.0, 6.5]])
    d = {"members": np.array([0, 1, 2]), "member_offsets": np.array([0, 3])}
    (poly,) = F.cell_polygons(d, pos, box)
    np.testing.assert_allclose(poly, [[9.5, 5.0], [10.5, 5.0], [10.0, 6.5]])


def test_size_fits_distinguish_power_law_from_exponential():
    rng = np.random.default_rng(0)
    pw = 0.6 * (1 - rng.random(5000)) ** (-1 / 1.0)        # alpha = 2
    fp = F.size_fits(pw)
    assert abs(fp["alpha"] - 2.0) < 0.1 and fp["favoured"] == "power law"
    ex = 0.6 + rng.exponential(2.0, 5000)
    fe = F.size_fits(ex)
    assert abs(fe["lambda"] - 0.5) < 0.05 and fe["favoured"] == "exponential"
    assert F.size_fits(np.array([1.0]))["favoured"] == "n/a"


def test_make_figures_script(runs, tmp_path):
    script = os.path.join(os.path.dirname(__file__), "..", "viz", "make_figures.py")
    r = subprocess.run([sys.executable, script, runs[0].path, runs[1].path, "--out",
                        str(tmp_path), "--no-pdf", "--only", "fig02", "fig04"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(tmp_path)) == ["fig02_e_logp.png", "fig04_z_e.png"]
