"""Every figure runs headless on small run files and writes a non-empty image."""

from __future__ import annotations

import os
import subprocess
import sys

import imageio.v3 as iio
import pytest

import numpy as np

import conftest_figures as CF
from taichi_dem.analysis.ellipse_model import model_curves
from taichi_dem.analysis.results import read_cells
from taichi_dem.pictures import figures as F


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    p1 = CF.make_run_file(d / "mu05.h5", mu=0.5, n_steps=4, seed=0)
    p2 = CF.make_run_file(d / "mu10.h5", mu=10.0, n_steps=3, seed=3)
    return [F.load_run(p1), F.load_run(p2)]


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


@pytest.fixture()
def drawn(monkeypatch):
    """The matplotlib Figures the figure functions save, in order."""
    figs = []
    save = F._save

    def keep(fig, *a, **k):
        figs.append(fig)
        return save(fig, *a, **k)

    monkeypatch.setattr(F, "_save", keep)
    return figs


def _line(ax, label):
    (line,) = [ln for ln in ax.get_lines() if ln.get_label() == label]
    return line


def test_fig2_draws_e_and_e_union_of_the_table(runs, tmp_path, drawn):
    F.fig2_e_logp(runs, str(tmp_path), pdf=False)
    ax = drawn[0].axes[0]
    for r in runs:
        for col in ("e", "e_union"):
            line = _line(ax, f"{r.label}, {col}")
            np.testing.assert_array_equal(line.get_xdata(), r.steps["p"])
            np.testing.assert_array_equal(line.get_ydata(), r.steps[col])


def test_fig12_points_are_the_cells_files_ba_by_order(runs, tmp_path, drawn):
    F.fig12_ba_p(runs, str(tmp_path), pdf=False)
    fig = drawn[0]
    assert len(fig.axes) == 3
    for ax, est, words in zip(fig.axes[1:], ("area_tensor", "vertex_ellipse"),
                              ("area second-moment tensor", "vertex ellipse")):
        assert words in ax.get_title()
        for r in runs:
            cells = read_cells(r.path)
            for label in cells[0].ba_by_order:
                line = _line(ax, (f"c ≥ {label[2:]}" if label.startswith(">=") else f"c = {label}") + f", {r.label}")
                np.testing.assert_array_equal(line.get_xdata(), [st.p for st in cells])
                np.testing.assert_array_equal(line.get_ydata(), [st.ba_by_order[label][est] for st in cells])
    ax = fig.axes[0]
    for r in runs:
        line = _line(ax, f"{r.label}, vertex ellipse, c ≥ 5")
        np.testing.assert_array_equal(line.get_ydata(), [st.ellipse_aspect_ratio_mean_c5 for st in r.cells])
        line = _line(ax, f"{r.label}, area second-moment tensor, all")
        np.testing.assert_array_equal(line.get_ydata(), [st.aspect_ratio_mean for st in r.cells])


def test_fig9_models_with_sides_2R_and_the_mean_bond(runs, tmp_path, drawn):
    F.fig9_c_v(runs, str(tmp_path), pdf=False, betas=(1.0, 0.5))
    ax = drawn[0].axes[0]
    r = runs[0]
    bond = r.cells[-1].bond_length_mean / r.radius
    assert 1.5 < bond < 2.0 + 1e-9  # fixture contacts: touching or overlapping
    dashed = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    dotted = [ln for ln in ax.get_lines() if ln.get_linestyle() == ":"]
    assert len(dashed) == len(dotted) == 2
    cs = dashed[0].get_xdata()
    full = model_curves(cs, (1.0, 0.5))["v_over_vg"]
    np.testing.assert_allclose([ln.get_ydata() for ln in dashed], full, rtol=1e-12)
    np.testing.assert_allclose([ln.get_ydata() for ln in dotted], full * (bond / 2) ** 2, rtol=1e-12)
    assert "sides 2R" in dashed[0].get_label() and "sides l̄" in dotted[0].get_label()


def test_fig10_draws_both_ellipses_of_each_cell(runs, tmp_path, drawn):
    F.fig10_ellipses(runs, str(tmp_path), pdf=False)
    st = runs[0].cells[-1]
    axes = [ax for ax in drawn[0].axes if ax.patches]
    assert axes
    for ax in axes:
        by = {p.get_gid(): p for p in ax.patches if p.get_gid()}
        t, v = by["area_tensor"], by["vertex_ellipse"]
        # the title's b/a of both estimators are the drawn ellipses' axis ratios
        c = int(ax.get_title().split(",")[0].split("=")[1])
        ks = np.flatnonzero((st.order == c) & np.isclose(st.ellipse_aspect_ratio, v.height / v.width))
        assert ks.size, (c, v.height / v.width)
        assert np.any(np.isclose(st.aspect_ratio[ks], t.height / t.width, rtol=1e-9))
    assert "vertex ellipse" in drawn[0]._suptitle.get_text()


def test_fig8_draws_the_csn_fit_of_each_step(runs, tmp_path, drawn):
    F.fig8_pv(runs, str(tmp_path), pdf=False)
    ax = drawn[0].axes[0]
    fits = [ln for ln in ax.get_lines() if ln.get_label().startswith("fit, α")]
    steps = [st for st in runs[0].cells if np.isfinite(st.tail["alpha"])]
    assert fits and len(fits) <= len(steps)
    for ln in fits:
        alpha = float(ln.get_label().split("=")[1].split("±")[0])
        (st,) = [s for s in steps if f"{s.tail['alpha']:.2f}" == f"{alpha:.2f}"][:1]
        t = st.tail
        x0, y0 = ln.get_xdata()[0], ln.get_ydata()[0]
        assert x0 == pytest.approx(t["xmin"]) and y0 == pytest.approx(t["n_tail"] / t["n"] * (t["alpha"] - 1) / t["xmin"])


def test_cell_figures_explain_missing_companion_file(tmp_path):
    p = CF.make_run_file(tmp_path / "run.h5", n_steps=2, with_cells=False)
    rd = F.load_run(p)
    assert rd.cells is None  # a cells file exists only if with_cells; never here
    msgs = []
    out = F.make_figures([rd], str(tmp_path / "figs"), pdf=False, log=msgs.append)
    assert {"fig02", "fig03", "fig04"} <= set(out)
    assert "fig05" not in out and "fig12" not in out
    skipped = [m for m in msgs if m.startswith("fig05")]
    assert skipped
    assert "taichi-dem cells" in skipped[0]


def test_run_in_progress_gives_figures_of_steps_done(tmp_path):
    """Cells only for the first steps (analysis lagging behind the run)."""
    p = CF.make_run_file(tmp_path / "run.h5", n_steps=3)
    rd = F.load_run(p)
    rd.cells = rd.cells[:2]
    out = F.make_figures([rd], str(tmp_path / "figs"), pdf=False, which=["fig02", "fig12"])
    assert set(out) == {"fig02", "fig12"}


def test_make_figures_script(runs, tmp_path):
    script = os.path.join(os.path.dirname(__file__), "..", "viz", "make_figures.py")
    r = subprocess.run([sys.executable, script, runs[0].path, runs[1].path, "--out",
                        str(tmp_path), "--no-pdf", "--only", "fig02", "fig04"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(tmp_path)) == ["fig02_e_logp.png", "fig04_z_e.png"]
