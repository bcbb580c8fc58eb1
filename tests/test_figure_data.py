"""What Figs. 2, 4, 5, 6, 7, 8 and 11 and the report show, against the run files and independent
counts: the figure functions draw into matplotlib figures that are kept here (their ``_save``
is replaced) and the plotted artists are read back. tests/test_figures.py checks that every
figure is written; Figs. 9, 10 and 12 are checked with their statistics in test_stats.py.
"""

from __future__ import annotations

import html
import math
import re

import numpy as np
import pytest

import conftest_figures as CF
from taichi_dem.pictures import figures as F
from taichi_dem.pictures import report as REP
from taichi_dem.storage.reader import RunReader


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    return [F.load_run(CF.make_run_file(d / "mu05.h5", mu=0.5, n_steps=4, seed=0)),
            F.load_run(CF.make_run_file(d / "mu10.h5", mu=10.0, n_steps=3, seed=3))]


@pytest.fixture()
def drawn(monkeypatch, tmp_path):
    """drawn(fig_function, runs) -> the matplotlib Figure it made (instead of the saved file)."""
    figs = []
    monkeypatch.setattr(F, "_save", lambda fig, out_dir, name, pdf: figs.append(fig) or [name])

    def draw(function, runs):
        function(runs, str(tmp_path))
        return figs[-1]

    yield draw
    for fig in figs:
        F._mpl().close(fig)


def _table(run):
    with RunReader(run.path) as r:
        return r.load_steps()


def _prune(pairs, n):
    """Contacts left after removing discs with < 2 contacts until none is left (numpy)."""
    keep = np.ones(len(pairs), bool)
    while True:
        deg = np.bincount(pairs[keep].ravel(), minlength=n)
        drop = keep & ((deg[pairs[:, 0]] < 2) | (deg[pairs[:, 1]] < 2))
        if not drop.any():
            return pairs[keep]
        keep &= ~drop


def _shoelace(p):
    """(area, area centroid) of a polygon (K, 2)."""
    x, y = p[:, 0], p[:, 1]
    xs, ys = np.roll(x, -1), np.roll(y, -1)
    cross = x * ys - xs * y
    a = 0.5 * cross.sum()
    return abs(a), np.array([((x + xs) * cross).sum(), ((y + ys) * cross).sum()]) / (6 * a)


def test_fig2_points_are_the_load_step_table(runs, drawn):
    ax = drawn(F.fig2_e_logp, runs).axes[0]
    assert ax.get_xscale() == "log"
    lines = ax.get_lines()
    assert [ln.get_label() for ln in lines] == ["μ = 0.5, e", "μ = 0.5, e_union", "μ = 10, e",
                                                 "μ = 10, e_union"]
    for k, run in enumerate(runs):
        t = _table(run)
        for ln, col in zip(lines[2 * k: 2 * k + 2], ("e", "e_union")):
            np.testing.assert_array_equal(ln.get_xdata(), t["p"])
            np.testing.assert_array_equal(ln.get_ydata(), t[col])


def test_fig4_points_are_the_load_step_table(runs, drawn):
    lines = drawn(F.fig4_z_e, runs).axes[0].get_lines()
    assert len(lines) == 4
    for k, run in enumerate(runs):
        t = _table(run)
        for ln, col in zip(lines[2 * k: 2 * k + 2], ("z", "z_without_rattlers")):
            np.testing.assert_array_equal(ln.get_xdata(), t["e"])
            np.testing.assert_array_equal(ln.get_ydata(), t[col])


def test_fig5_points_satisfy_eq2_with_z_of_the_pruned_contacts(runs, drawn):
    lines = drawn(F.fig5_c_z, runs).axes[0].get_lines()
    points, curve = lines[:2], lines[2]
    for ln, run in zip(points, runs):
        z_want = []
        for i in range(run.n_steps):  # z of the pruned contact graph of the stored snapshot
            snap = run.snapshot(i)
            kept = _prune(snap.contacts.pairs, len(snap.state.position))
            z_want.append(2 * len(kept) / len(np.unique(kept)))
        z, c = ln.get_xdata(), ln.get_ydata()
        np.testing.assert_allclose(z, z_want, rtol=1e-12)
        np.testing.assert_allclose(c, [np.mean(st.order) for st in run.cells], rtol=1e-12)
        np.testing.assert_allclose(c, 2 * z / (z - 2), rtol=1e-9)  # eq. 2, exact on the torus
    zz = curve.get_xdata()
    np.testing.assert_allclose(curve.get_ydata(), 2 * zz / (zz - 2), rtol=1e-12)
    assert curve.get_label() == "c̄ = 2z̄/(z̄ − 2)"


def _step_lines(ax, run):
    lines = ax.get_lines()
    assert [ln.get_label() for ln in lines][:run.n_steps] == \
        [f"step {i + 1}" for i in range(run.n_steps)]
    return lines[:run.n_steps]


def test_fig7_histogram_sums_to_the_cell_count(runs, drawn):
    run = runs[0]
    ax = drawn(F.fig7_pc, runs).axes[0]
    for ln, st in zip(_step_lines(ax, run), run.cells):
        c, P = ln.get_xdata(), ln.get_ydata()
        counts = np.bincount(st.order)
        np.testing.assert_array_equal(c, np.flatnonzero(counts))
        np.testing.assert_allclose(P * len(st.order), counts[c], rtol=1e-12)
        assert P.sum() == pytest.approx(1.0, rel=1e-12)


def test_fig8_density_counts_cells_in_log_bins(runs, drawn):
    run = runs[0]
    ax = drawn(F.fig8_pv, runs).axes[0]
    half = 10 ** (1 / 16)  # 8 bins per decade (stats.volume_distribution): edges c / h, c h
    for ln, st in zip(_step_lines(ax, run), run.cells):
        centers, dens = ln.get_xdata(), ln.get_ydata()
        v = st.area_over_vg
        lo, hi = centers / half, centers * half
        counts = np.array([np.sum((v >= a) & (v < b)) for a, b in zip(lo, hi)])
        assert counts.sum() == len(v) and np.all(counts > 0)
        np.testing.assert_allclose(dens * len(v) * (hi - lo), counts, rtol=1e-9)


def test_fig11_density_counts_cells_in_aspect_bins(runs, drawn):
    run = runs[0]
    ax = drawn(F.fig11_pba, runs).axes[0]
    for ln, st in zip(_step_lines(ax, run), run.cells):
        centers, dens = ln.get_xdata(), ln.get_ydata()
        np.testing.assert_allclose(centers, (np.arange(20) + 0.5) / 20, rtol=1e-12)
        counts = np.array([np.sum((st.aspect_ratio >= c - 0.025) & (st.aspect_ratio < c + 0.025))
                           for c in centers])
        assert counts.sum() == len(st.aspect_ratio)
        np.testing.assert_allclose(dens * len(st.aspect_ratio) * 0.05, counts, rtol=1e-9)


def test_fig6_polygons_are_the_cells_coloured_by_order(runs, drawn):
    """Both panels (first and last load step): every drawn polygon is a cell (its area and
    centroid) with as many vertices as its colour value, its order; every cell is drawn (the
    60 R window covers the whole box of the fixture)."""
    run = runs[0]
    fig = drawn(F.fig6_cells, runs)
    panels = [ax for ax in fig.axes if ax.get_title().startswith("step ")]
    assert len(panels) == 2
    for ax, i in zip(panels, (0, run.n_steps - 1)):
        st = run.cells[i]
        box = run.snapshot(i).state.box
        polys = ax.collections[0]
        values = np.asarray(polys.get_array())
        drawn_cells = set()
        for path, val in zip(polys.get_paths(), values):
            p = path.vertices[:-1] if np.array_equal(path.vertices[0], path.vertices[-1]) \
                else path.vertices
            area, centroid = _shoelace(p)
            d = st.centroid - centroid
            d -= box * np.round(d / box)
            k = int(np.argmin(np.einsum("ij,ij->i", d, d)))
            assert np.linalg.norm(d[k]) < 1e-9 * run.radius
            assert area == pytest.approx(st.area[k], rel=1e-9)
            assert len(p) == val == st.order[k]
            drawn_cells.add(k)
        assert drawn_cells == set(range(st.n_cells))


def _report_rows(text, k):
    """Rows (lists of cell strings) of the k-th per-step table of a report."""
    table = text.split("<h3>Per load step</h3>")[k + 1].split("</table>")[0]
    return [[html.unescape(c) for c in re.findall(r"<td>(.*?)</td>", row)]
            for row in re.findall(r"<tr>(<td>.*?)</tr>", table)]


def _num(cell):
    return math.nan if cell == "–" else float(cell)


def test_report_numbers_are_the_run_files(runs, tmp_path, monkeypatch):
    """The per-step tables and the metadata of the report (its figures: tests/test_report.py,
    left out here: 40 s) against the run files and their cells."""
    monkeypatch.setattr(REP, "make_figures", lambda *a, **k: {})
    out = tmp_path / "r.html"
    REP.build_report([r.path for r in runs], str(out), log=lambda m: None)
    text = out.read_text(encoding="utf-8")
    for k, run in enumerate(runs):
        t = _table(run)
        rows = _report_rows(text, k)
        assert len(rows) == run.n_steps
        head = re.findall(r"<th>(.*?)</th>", text.split("<h3>Per load step</h3>")[k + 1])
        head = [html.unescape(h) for h in head]
        for i, row in enumerate(rows):
            st = run.cells[i]
            got = dict(zip(head, row))
            assert got["step"] == str(i + 1)
            assert got["equilibrated"] == ("yes" if t["equilibrated"][i] else "no")
            assert got["static"] == {1: "yes", 0: "no", -1: "–"}[int(t["static"][i])]
            tail = st.tail
            want = {"p_ext (N/m)": t["p_ext"][i], "p (N/m)": t["p"][i], "P*": t["P_star"][i],
                    "e": t["e"][i], "e_union": t["e_union"][i], "z̄ (all)": t["z"][i],
                    "z̄ (no rattlers)": t["z_without_rattlers"][i], "c̄": np.mean(st.order),
                    "2z̄/(z̄−2)": 2 * st.z / (st.z - 2),
                    "⟨b/a⟩": np.mean(st.aspect_ratio[~st.encloses_floating]),
                    "⟨b/a⟩ vertex ellipse": np.mean(st.ellipse_aspect_ratio[~st.encloses_floating]),
                    "cells": len(st.order), "x_min": tail["xmin"], "α (power law)": tail["alpha"],
                    "± α": tail["alpha_err"], "p_gof": tail["p_gof"]}
            for name, value in want.items():  # four significant digits
                assert _num(got[name]) == pytest.approx(value, rel=6e-4, nan_ok=True), (i, name)
            assert got["preferred"] == tail["preferred"].replace("_", " ")
        # metadata: particles, snapshots, steps and steps/s summed over the load steps
        with RunReader(run.path) as r:
            n, snaps = r.n_particles, r.n_snapshots
        meta = text.split(f"<h2>Run {run.label}</h2>")[1].split("</table>")[0]
        items = dict(re.findall(r"<th style='text-align:left'>(.*?)</th><td style='text-align:"
                                r"left'>(.*?)</td>", meta))
        assert int(items["particles"]) == n and int(items["snapshots"]) == snaps
        assert int(items["load steps recorded"]) == run.n_steps
        assert float(items["time steps"]) == t["steps"].sum()
        assert float(items["steps/s"]) == pytest.approx(t["steps"].sum() / t["wall_s"].sum(),
                                                        rel=1e-5)
