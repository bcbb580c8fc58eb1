"""The paper's figures (Figs. 2-12) from one or more run files, matplotlib Agg, PNG (+ PDF).

Several run files are the friction cases (labelled by mu, the ``mu`` column of the load-step
table). Figures 2 and 4 need only the load-step table (:meth:`RunReader.load_steps`); the cell
figures (5-12) need the companion cells file (``taichi-dem cells RUN.h5``), read as one
:class:`~taichi_dem.analysis.results.LoadStepCells` per load step. Every statistic drawn is the
one of :mod:`taichi_dem.analysis.stats` (distributions, per-step means, the tail fits of
:mod:`taichi_dem.analysis.tailfit` kept in the cells file), of :mod:`taichi_dem.analysis.cells`
(cell polygons, shapes, eq. 2), of :mod:`taichi_dem.analysis.shape` (vertex ellipses) or of
:mod:`taichi_dem.analysis.ellipse_model` (Fig. 9 lines). Each figure of cell shapes says in its
title which estimator it draws: the area second-moment tensor or the vertex ellipse. A run still
in progress gives the figures of the load steps done so far.

Entry point: :func:`make_figures` (``viz/make_figures.py RUN.h5 [RUN2.h5 ...] --out DIR``).

This module is a little over 500 lines: one function per figure of the paper (eleven), sharing
the run loading and plotting helpers; splitting them would scatter those helpers.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from taichi_dem.analysis.cells import cell_polygons, mean_order_of_z, polygon_shape
from taichi_dem.analysis.ellipse_model import model_curves
from taichi_dem.analysis.results import LoadStepCells, read_cells
from taichi_dem.analysis.shape import vertex_ellipses
from taichi_dem.analysis.stats import (ESTIMATORS, aspect_distribution, order_distribution,
                                       volume_distribution)
from taichi_dem.pictures.render import render_snapshot, write_png
from taichi_dem.storage.durable import atomic_write
from taichi_dem.storage.reader import RunReader
from taichi_dem.storage.snapshot import Snapshot

__all__ = ["RunData", "load_run", "make_figures", "FIGURES", "STEP_COLUMNS"]

# the load-step table columns the figures and the report read
STEP_COLUMNS = ("index", "p_ext", "P_star", "p", "e", "e_union", "z", "z_without_rattlers",
                "equilibrated", "static", "steps", "wall_s", "mu")
ESTIMATOR_WORDS = {"area_tensor": "area second-moment tensor", "vertex_ellipse": "vertex ellipse"}


def _mpl():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


# ----------------------------------------------------------------------------- data
@dataclass
class RunData:
    """One run file as the figures and the report read it.

    steps: the load-step table {column: (S,) array} (:meth:`RunReader.load_steps`); config and
    config_toml: the run's configuration; radius: disc radius R (m); version: run-file schema
    version; cells: one :class:`LoadStepCells` per analysed load step, or None with the reason
    in ``cells_error`` (no companion file yet).
    """

    path: str
    steps: dict[str, np.ndarray]
    config: dict
    config_toml: str
    radius: float
    version: int
    n_particles: int
    n_snapshots: int
    cells: list[LoadStepCells] | None = None
    cells_error: str | None = None
    _snapshots: dict = field(default_factory=dict, repr=False)

    @property
    def n_steps(self) -> int:
        return int(len(self.steps["index"]))

    @property
    def mu(self) -> float:
        """Friction coefficient of the run (load-step table), nan before its first load step."""
        return float(self.steps["mu"][0]) if self.n_steps else float("nan")

    @property
    def label(self) -> str:
        return f"μ = {self.mu:g}" if np.isfinite(self.mu) else os.path.basename(self.path)

    def snapshot(self, i: int) -> Snapshot:
        """Equilibrated snapshot of load step i (read on demand, cached)."""
        if i not in self._snapshots:
            with RunReader(self.path) as run:
                self._snapshots[i] = run.load_step_snapshot(i)
        return self._snapshots[i]


def load_run(path: str, cells: bool = True) -> RunData:
    """Load-step table, config and (if present) the cells of a run file.

    A missing cells companion file is not an error here: ``cells`` stays None and
    ``cells_error`` holds the MissingDataError message (naming ``taichi-dem cells RUN.h5``).
    Raises ValueError when the load-step table lacks one of :data:`STEP_COLUMNS`.
    """
    with RunReader(path) as run:
        missing = [c for c in STEP_COLUMNS if c not in run.columns]
        if missing:
            raise ValueError(f"{path}: the load-step table has no column {missing}; the figures "
                             f"and the report read {list(STEP_COLUMNS)}")
        rd = RunData(path=os.fspath(path), steps=run.load_steps(), config=run.config,
                     config_toml=run.config_toml, radius=run.radius, version=run.version,
                     n_particles=run.n_particles, n_snapshots=run.n_snapshots)
    if cells:
        try:
            rd.cells = read_cells(path)
        except FileNotFoundError as exc:  # MissingDataError is a FileNotFoundError
            rd.cells_error = str(exc)
    return rd


def _choose_steps(n: int, k: int = 5) -> list[int]:
    if n <= k:
        return list(range(n))
    return sorted(set(np.round(np.linspace(0, n - 1, k)).astype(int).tolist()))


def _per_step(run: RunData, steps=None) -> list[LoadStepCells]:
    n = len(run.cells)
    return [run.cells[i] for i in (_choose_steps(n) if steps is None else [s for s in steps if s < n])]


# ----------------------------------------------------------------------------- figures
def _save(fig, out_dir: str, name: str, pdf: bool) -> list[str]:
    paths = []
    for ext in (("png", "pdf") if pdf else ("png",)):
        p = os.path.join(out_dir, f"{name}.{ext}")
        atomic_write(p, lambda tmp: fig.savefig(tmp, format=ext, dpi=130 if ext == "png" else None,
                                                bbox_inches="tight"))
        paths.append(p)
    _mpl().close(fig)
    return paths


def _need_cells(runs: Sequence[RunData]) -> list[RunData]:
    ok = [r for r in runs if r.cells]
    if not ok:
        msgs = "; ".join(r.cells_error or f"{r.path}: no cells" for r in runs)
        raise FileNotFoundError(msgs)
    return ok


def fig2_e_logp(runs, out_dir, pdf=True):
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(5, 4))
    for k, r in enumerate(runs):
        ax.semilogx(r.steps["p"], r.steps["e"], "o-", color=f"C{k}", label=f"{r.label}, e")
        ax.semilogx(r.steps["p"], r.steps["e_union"], "s--", color=f"C{k}", mfc="none",
                    label=f"{r.label}, e_union")
    ax.set_xlabel("pressure p (N/m)")
    ax.set_ylabel("void ratio")
    ax.set_title("Fig. 2: e – log p (e: overlaps counted twice, e_union: once)", fontsize=9)
    ax.legend()
    return _save(fig, out_dir, "fig02_e_logp", pdf)


def fig4_z_e(runs, out_dir, pdf=True):
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(5, 4))
    for k, r in enumerate(runs):
        col = f"C{k}"
        ax.plot(r.steps["e"], r.steps["z"], "o-", color=col, label=f"{r.label}, all discs")
        ax.plot(r.steps["e"], r.steps["z_without_rattlers"], "s--", color=col, mfc="none",
                label=f"{r.label}, without rattlers")
    ax.set_xlabel("void ratio e")
    ax.set_ylabel("mean coordination number z̄")
    ax.set_title("Fig. 4: z̄ versus e")
    ax.legend(fontsize=8)
    return _save(fig, out_dir, "fig04_z_e", pdf)


def fig5_c_z(runs, out_dir, pdf=True):
    plt = _mpl()
    runs = _need_cells(runs)
    fig, ax = plt.subplots(figsize=(5, 4))
    zs = []
    for k, r in enumerate(runs):
        z = np.array([st.z for st in r.cells])
        zs.append(z)
        ax.plot(z, [st.c_mean for st in r.cells], "o", color=f"C{k}", label=r.label)
    zall = np.concatenate(zs)
    zall = zall[np.isfinite(zall)]
    if zall.size:
        zz = np.linspace(max(2.2, zall.min() - 0.2), zall.max() + 0.2, 100)
        ax.plot(zz, mean_order_of_z(zz), "k-", lw=1, label="c̄ = 2z̄/(z̄ − 2)")
    ax.set_xlabel("mean coordination number z̄ (pruned contact graph)")
    ax.set_ylabel("mean cell order c̄")
    ax.set_title("Fig. 5: c̄ versus z̄")
    ax.legend()
    return _save(fig, out_dir, "fig05_c_z", pdf)


def _step_curves(runs, steps, curve, plot: str):
    """Figure with one curve per chosen load step of the first run with cells: ``curve(st)`` ->
    (x, y), nothing drawn where x is empty; ``plot`` names the Axes method (plot, semilogy, ...).
    Returns (that run, fig, ax, [(step, its line) drawn])."""
    plt = _mpl()
    r = _need_cells(runs)[0]
    fig, ax = plt.subplots(figsize=(5, 4))
    drawn = []
    for st in _per_step(r, steps):
        x, y = curve(st)
        if len(x):
            drawn.append((st, getattr(ax, plot)(x, y, "o-", ms=3, label=f"step {st.load_step + 1}")[0]))
    return r, fig, ax, drawn


def _finish(fig, ax, out_dir, name, pdf, xlabel, ylabel, title, legend_size=8) -> list[str]:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=legend_size)
    return _save(fig, out_dir, name, pdf)


def fig7_pc(runs, out_dir, pdf=True, steps=None):
    def curve(st):
        pc = order_distribution(st.order)
        return pc["c"], pc["P"]

    r, fig, ax, _ = _step_curves(runs, steps, curve, "semilogy")
    return _finish(fig, ax, out_dir, "fig07_pc", pdf, "cell order c", "P(c)",
                   f"Fig. 7: P(c), {r.label}")


def fig8_pv(runs, out_dir, pdf=True, steps=None):
    """P(v_c/v_g) per chosen step with its CSN power-law fit (cells file ``tail``): the density
    (n_tail/n) (alpha - 1)/x_min (x/x_min)^-alpha from x_min on, in the step's colour."""
    def curve(st):
        pv = volume_distribution(st.area_over_vg)
        m = pv["count"] > 0
        return pv["centers"][m], pv["density"][m]

    r, fig, ax, drawn = _step_curves(runs, steps, curve, "loglog")
    for st, line in drawn:
        t = st.tail
        if np.isfinite(t["alpha"]):
            v = st.area_over_vg
            xx = np.logspace(np.log10(t["xmin"]), np.log10(v.max()), 20)
            dens = t["n_tail"] / t["n"] * (t["alpha"] - 1) / t["xmin"] * (xx / t["xmin"]) ** -t["alpha"]
            ax.loglog(xx, dens, "-", lw=2.5, alpha=0.35, color=line.get_color(),
                      label=f"fit, α = {t['alpha']:.2f} ± {t['alpha_err']:.2f} ({t['preferred'].replace('_', ' ')})")
    xl = ax.get_xlim()
    if np.all(np.isfinite(xl)) and xl[0] > 0:
        xx = np.logspace(np.log10(max(xl[0], 1)), np.log10(xl[1]), 10)
        ax.loglog(xx, 0.5 * xx ** -2.0, "k--", lw=1, label="slope −2")
    return _finish(fig, ax, out_dir, "fig08_pv", pdf, "normalised cell volume v_c / v_g",
                   "P(v_c / v_g)", f"Fig. 8: P(v_c/v_g), {r.label}; CSN power-law fits from x_min",
                   legend_size=6)


def fig9_c_v(runs, out_dir, pdf=True, betas=(1.0, 0.75, 0.5, 0.3)):
    """c vs v_c/v_g with the elliptical-polygon model of sides 2R (dashed) and of sides the mean
    bond length 2R - mean overlap of the last step with cells (dotted; cells file
    ``bond_length_mean``)."""
    plt = _mpl()
    r = _need_cells(runs)[0]
    fig, ax = plt.subplots(figsize=(5, 4))
    cmax = 3
    for st in r.cells:
        if st.n_cells:
            ax.plot(st.order, st.area_over_vg, ".", ms=2, alpha=0.5, label=f"step {st.load_step + 1}")
            cmax = max(cmax, int(st.order.max()))
    grid = np.array([3, 4, 5, 6, 7, 8, 10, 12, 14, 17, 20, 25, 30, 40, 50, 65, 80, 100])
    cs = grid[grid <= max(cmax, 4)]      # the model is solved per (c, beta): keep it sparse
    last = r.cells[-1]
    bond = last.bond_length_mean / r.radius
    for side, style, what in ((2.0, "--", "sides 2R"),
                              (bond, ":", f"sides l̄ = {bond / 2:.3f}·2R (step {last.load_step + 1})")):
        if not np.isfinite(side):
            continue
        model = model_curves(cs, betas, side=side)
        for i, (beta, y) in enumerate(zip(model["beta"], model["v_over_vg"])):
            ax.plot(cs, y, "k" + style, lw=1, alpha=0.3 + 0.7 * beta,
                    label=f"elliptical polygons, {what}" if i == 0 else None)
            if side == 2.0:
                ax.annotate(f"β={beta:g}", (cs[-1], y[-1]), fontsize=7)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("cell order c")
    ax.set_ylabel("normalised cell volume v_c / v_g")
    ax.set_title(f"Fig. 9: c vs v_c/v_g, {r.label}; lines: elliptical polygons", fontsize=9)
    ax.legend(fontsize=7, markerscale=4)
    return _save(fig, out_dir, "fig09_c_v", pdf)


def fig11_pba(runs, out_dir, pdf=True, steps=None):
    def curve(st):
        pa = aspect_distribution(st.aspect_ratio)
        return (pa["centers"], pa["density"]) if st.n_cells else ((), ())

    r, fig, ax, _ = _step_curves(runs, steps, curve, "plot")
    return _finish(fig, ax, out_dir, "fig11_pba", pdf, "cell aspect ratio b/a", "P(b/a)",
                   f"Fig. 11: P(b/a), {r.label} ({ESTIMATOR_WORDS['area_tensor']})")


def fig12_ba_p(runs, out_dir, pdf=True):
    """(a) <b/a> over all cells and over c >= 5, both estimators; (b), (c) <b/a> per order class
    (cells file ``ba_by_order``) for the area tensor and the vertex ellipse. Runs by marker and
    line style, order classes by colour."""
    plt = _mpl()
    runs = _need_cells(runs)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    styles = [("o", "-"), ("s", "--"), ("^", ":"), ("v", "-.")]
    # all cells, and cells of order c >= 5 only: triangles (most cells in a cohesive packing)
    # are nearly equilateral whatever the load, so they dominate and mask the trend of the rest
    ax = axes[0]
    for k, r in enumerate(runs):
        p = [st.p for st in r.cells]
        for j, (est, pre) in enumerate((("area_tensor", ""), ("vertex_ellipse", "ellipse_"))):
            mk, ls = styles[j]
            for sub, face in (("", None), ("_c5", "none")):
                ax.semilogx(p, [getattr(st, f"{pre}aspect_ratio_mean{sub}") for st in r.cells],
                            marker=mk, ls=ls, color=f"C{k}", mfc=face,
                            label=f"{r.label}, {ESTIMATOR_WORDS[est]}, {'c ≥ 5' if sub else 'all'}")
    ax.set_xlabel("pressure p (N/m)")
    ax.set_ylabel("mean cell aspect ratio ⟨b/a⟩")
    ax.set_title("(a) all cells (filled) and c ≥ 5 (open)", fontsize=9)
    ax.legend(fontsize=6)
    for ax, est in zip(axes[1:], ESTIMATORS):
        for k, r in enumerate(runs):
            mk, ls = styles[k % len(styles)]
            labels = list(r.cells[0].ba_by_order)
            p = [st.p for st in r.cells]
            for j, label in enumerate(labels):
                mean = np.array([st.ba_by_order[label][est] for st in r.cells])
                sem = np.array([st.ba_by_order[label][f"{est}_sem"] for st in r.cells])
                name = f"c {label.replace('>=', '≥ ')}" if label.startswith(">=") else f"c = {label}"
                ax.semilogx(p, mean, marker=mk, ls=ls, color=f"C{j}",
                            label=name + (f", {r.label}" if len(runs) > 1 else ""))
                ax.fill_between(p, mean - sem, mean + sem, color=f"C{j}", alpha=0.12, lw=0)
        ax.set_xlabel("pressure p (N/m)")
        ax.set_ylabel("⟨b/a⟩ at fixed order")
        ax.set_title(f"({'bc'[ESTIMATORS.index(est)]}) per order class, {ESTIMATOR_WORDS[est]} "
                     "(band: ± standard error)", fontsize=9)
        ax.legend(fontsize=6, ncol=2)
    fig.suptitle("Fig. 12: ⟨b/a⟩ versus p (cells holding a floating cluster excluded)")
    return _save(fig, out_dir, "fig12_ba_p", pdf)


def fig6_cells(runs, out_dir, pdf=True, steps=None, color_by="order", window=None):
    """Cells coloured by order c (or ``color_by="v"`` for v_c/v_g) for two load steps.

    ``window``: (x0, y0, w, h) in units of R to zoom (default: a square of 60 R)."""
    plt = _mpl()
    from matplotlib.collections import EllipseCollection, PolyCollection
    from matplotlib.colors import LogNorm, Normalize
    r = _need_cells(runs)[0]
    n = len(r.cells)
    steps = [0, n - 1] if steps is None else [s for s in steps if s < n]
    steps = sorted(set(steps))
    fig, axes = plt.subplots(1, len(steps), figsize=(5 * len(steps), 5), squeeze=False)
    R = r.radius
    for ax, i in zip(axes[0], steps):
        st = r.cells[i]
        snap = r.snapshot(st.load_step)
        box = snap.state.box
        polys = cell_polygons(st.members, st.member_offsets, snap.state.position, box)
        val = st.order if color_by == "order" else st.area_over_vg
        w = window or (0.0, 0.0, min(60.0, box[0] / R), min(60.0, box[1] / R))
        x0, y0, ww, hh = (np.asarray(w, dtype=float) * R)
        # shift polygons by box vectors into the window when possible
        shifted, vals = [], []
        for p, v in zip(polys, val):
            c = p.mean(axis=0)
            for sx in (-1, 0, 1):
                for sy in (-1, 0, 1):
                    q = p + box * np.array([sx, sy])
                    cq = c + box * np.array([sx, sy])
                    if x0 - 5 * R <= cq[0] <= x0 + ww + 5 * R and \
                            y0 - 5 * R <= cq[1] <= y0 + hh + 5 * R:
                        shifted.append(q)
                        vals.append(v)
        norm = Normalize(3, max(12, np.nanpercentile(val, 99) if len(val) else 12)) \
            if color_by == "order" else LogNorm(0.5, max(10, np.nanmax(val) if len(val) else 10))
        pc = PolyCollection(shifted, array=np.asarray(vals), cmap="viridis", norm=norm,
                            edgecolors="k", linewidths=0.3)
        ax.add_collection(pc)
        pos = snap.state.position
        reps = np.concatenate([pos + box * np.array([a, b]) for a in (-1, 0, 1)
                               for b in (-1, 0, 1)])
        m = (reps[:, 0] > x0 - 2 * R) & (reps[:, 0] < x0 + ww + 2 * R) & \
            (reps[:, 1] > y0 - 2 * R) & (reps[:, 1] < y0 + hh + 2 * R)
        ax.add_collection(EllipseCollection(2 * R, 2 * R, 0, units="xy", offsets=reps[m],
                                            offset_transform=ax.transData, facecolors="none",
                                            edgecolors="0.4", linewidths=0.3))
        ax.set_xlim(x0, x0 + ww)
        ax.set_ylim(y0, y0 + hh)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"step {st.load_step + 1}, p = {st.p:.3g} N/m")
        fig.colorbar(pc, ax=ax, shrink=0.8,
                     label="cell order c" if color_by == "order" else "v_c / v_g")
    fig.suptitle(f"Fig. 6: cell structure, {r.label}")
    return _save(fig, out_dir, "fig06_cells", pdf)


def fig10_ellipses(runs, out_dir, pdf=True, orders=(4, 6, 8, 12, 20, 40)):
    """A few actual cells (last step with cells) with both ellipses: the one with the same area
    second-moment tensor (red dashed) and the vertex ellipse (blue dotted)."""
    plt = _mpl()
    from matplotlib.patches import Ellipse, Polygon
    r = _need_cells(runs)[0]
    st = r.cells[-1]
    snap = r.snapshot(st.load_step)
    polys = cell_polygons(st.members, st.member_offsets, snap.state.position, snap.state.box)
    chosen = []
    for c in orders:
        ks = np.flatnonzero(st.order >= c)
        if ks.size:
            k = ks[np.argmin(st.order[ks])]
            if k not in chosen:
                chosen.append(int(k))
    if not chosen:
        chosen = list(range(min(len(polys), 4)))
    fig, axes = plt.subplots(1, max(1, len(chosen)), figsize=(2.6 * max(1, len(chosen)), 2.9),
                             squeeze=False)
    for ax, k in zip(axes[0], chosen):
        p = polys[k]
        shape = polygon_shape(p)
        a, b = shape["semi_axes"]
        ax.add_patch(Polygon(p, closed=True, fc="0.85", ec="k", lw=1))
        ax.plot(p[:, 0], p[:, 1], "k.", ms=4)
        ax.add_patch(Ellipse(shape["centroid"], 2 * a, 2 * b, angle=np.degrees(shape["orientation"]),
                             fc="none", ec="r", ls="--", lw=1.2, gid="area_tensor"))
        ve = vertex_ellipses(p, [0, len(p)])
        ax.add_patch(Ellipse(ve.centre[0], 2 * ve.a[0], 2 * ve.b[0],
                             angle=np.degrees(ve.orientation[0]), fc="none", ec="b", ls=":",
                             lw=1.2, gid="vertex_ellipse"))
        lo, hi = p.min(axis=0), p.max(axis=0)
        m = 0.15 * (hi - lo).max() + r.radius
        ax.set_xlim(lo[0] - m, hi[0] + m)
        ax.set_ylim(lo[1] - m, hi[1] + m)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"c = {int(st.order[k])}, b/a = {st.aspect_ratio[k]:.2f} (tensor), "
                     f"{st.ellipse_aspect_ratio[k]:.2f} (vertices)", fontsize=7)
    fig.suptitle(f"Fig. 10: cells and their ellipses (step {st.load_step + 1}, {r.label}; dashed "
                 "red: same area second-moment tensor; dotted blue: vertex ellipse)", fontsize=9)
    return _save(fig, out_dir, "fig10_ellipses", pdf)


def fig3_frames(runs, out_dir, pdf=False, steps=None, size=900):
    """Force-chain frames (render.py) for chosen load steps, as one tiled PNG per step."""
    r = runs[0]
    idx = _choose_steps(r.n_steps, 4) if steps is None else [s for s in steps if s < r.n_steps]
    paths = []
    for i in idx:
        img = render_snapshot(r.snapshot(i), r.radius, size=size,
                              caption=f"step {i + 1}, {r.label}")
        paths.append(write_png(os.path.join(out_dir, f"fig03_forces_step{i + 1:02d}.png"), img))
    return paths


FIGURES: dict[str, Callable] = {
    "fig02": fig2_e_logp, "fig03": fig3_frames, "fig04": fig4_z_e, "fig05": fig5_c_z,
    "fig06": fig6_cells, "fig07": fig7_pc, "fig08": fig8_pv, "fig09": fig9_c_v,
    "fig10": fig10_ellipses, "fig11": fig11_pba, "fig12": fig12_ba_p,
}
STEP_ONLY = ("fig02", "fig03", "fig04")


def make_figures(paths_or_runs: Sequence, out_dir: str, pdf: bool = True,
                 which: Sequence[str] | None = None, log=print) -> dict[str, list[str]]:
    """All figures for the given run files (or RunData); returns {name: [paths]}.

    Cell figures are skipped with the MissingDataError message when no run has cells; a
    figure that fails is reported and skipped, the others are still produced.
    """
    runs = [p if isinstance(p, RunData) else load_run(p) for p in paths_or_runs]
    runs = [r for r in runs if r.n_steps > 0] or runs
    out: dict[str, list[str]] = {}
    for name in (which or FIGURES):
        f = FIGURES[name]
        if not any(r.n_steps for r in runs):
            log(f"{name}: skipped (no load step recorded yet)")
            continue
        try:
            out[name] = f(runs, out_dir, pdf=pdf) if name != "fig03" else f(runs, out_dir)
        except FileNotFoundError as exc:
            log(f"{name}: skipped ({exc})")
        except Exception as exc:  # keep going: one broken figure must not hide the others
            log(f"{name}: failed ({type(exc).__name__}: {exc})")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="The paper's figures from run files")
    ap.add_argument("run_files", nargs="+")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--no-pdf", action="store_true")
    ap.add_argument("--only", nargs="*", default=None, choices=list(FIGURES))
    a = ap.parse_args(argv)
    try:
        res = make_figures(a.run_files, a.out, pdf=not a.no_pdf, which=a.only,
                           log=lambda m: print(m, file=sys.stderr))
    except (ValueError, FileNotFoundError) as exc:   # a run file that is not one: no traceback
        print(f"make_figures: error: {exc}", file=sys.stderr)
        return 2
    for k, v in res.items():
        print(k, " ".join(v))
    return 0 if res else 1
