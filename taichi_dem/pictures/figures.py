"""The paper's figures (Figs. 2-12) from one or more run files, matplotlib Agg, PNG (+ PDF).

Several run files are the friction cases (labelled by mu, from ``load_steps()["mu"]`` or the
config).  Figures 2 and 4 need only :meth:`RunReader.load_steps`; the cell figures (5-12) need
the companion cells file (``load_cells(run_path)``, written by ``taichi-dem cells RUN.h5``).
A run still in progress gives the figures of the load steps done so far.

Per-step cell dicts (from :func:`taichi_dem.storage.cellfile.load_cells`) are read through
:func:`cell_arrays`, which accepts the CellResult field names (``order``, ``area`` or
``area_over_vg``, ``aspect_ratio``, ``members``/``member_offsets``, ``z``, ``c_mean``, ...).

Entry point: :func:`make_figures` (``viz/make_figures.py RUN.h5 [RUN2.h5 ...] --out DIR``).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

__all__ = ["RunData", "load_run", "cell_arrays", "make_figures", "FIGURES", "size_fits",
           "cell_polygons", "ellipse_of_polygon"]


def _mpl():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


# ----------------------------------------------------------------------------- data
@dataclass
class RunData:
    path: str
    steps: dict[str, np.ndarray]
    config: dict
    radius: float
    mu: float
    version: Any = None
    config_toml: str = ""
    n_particles: int = 0
    n_snapshots: int = 0
    cells: list[dict] | None = None
    cells_error: str | None = None
    _snapshots: dict = field(default_factory=dict, repr=False)

    @property
    def label(self) -> str:
        return f"μ = {self.mu:g}" if np.isfinite(self.mu) else os.path.basename(self.path)

    @property
    def n_steps(self) -> int:
        return int(len(self.steps.get("index", [])))

    def snapshot(self, i: int):
        """Equilibrated snapshot of load step i (read on demand, cached)."""
        if i not in self._snapshots:
            from taichi_dem.storage.reader import RunReader
            with RunReader(self.path) as run:
                self._snapshots[i] = run.load_step_snapshot(i)
        return self._snapshots[i]


def _mu_of(steps, config) -> float:
    mu = steps.get("mu")
    if mu is not None and len(mu):
        return float(mu[0])
    for sec in ("physics", "contact", "model"):
        v = (config.get(sec) or {}).get("mu") if isinstance(config.get(sec), dict) else None
        if v is not None:
            return float(v)
    return float("nan")


def load_run(path: str, cells: bool = True) -> RunData:
    """Load-step table, config and (if present) the cells of a run file.

    A missing cells companion file is not an error here: ``cells`` stays None and
    ``cells_error`` holds the MissingDataError message (naming ``taichi-dem cells RUN.h5``).
    """
    from taichi_dem.storage.reader import RunReader
    with RunReader(path) as run:
        steps = {k: np.asarray(v) for k, v in run.load_steps().items()}
        rd = RunData(path=os.fspath(path), steps=steps, config=run.config, radius=run.radius,
                     mu=_mu_of(steps, run.config), version=run.version,
                     config_toml=getattr(run, "config_toml", ""),
                     n_particles=int(run.n_particles), n_snapshots=int(run.n_snapshots))
    if cells:
        try:
            from taichi_dem.storage.cellfile import load_cells
            rd.cells = list(load_cells(path))
        except FileNotFoundError as exc:  # MissingDataError is a FileNotFoundError
            rd.cells_error = str(exc)
        except ImportError as exc:
            rd.cells_error = f"cell analysis not available ({exc})"
    return rd


def cell_arrays(d: dict, radius: float | None = None) -> dict[str, np.ndarray]:
    """Per-cell arrays of one load step's cell dict: ``order``, ``v`` (= v_c / v_g),
    ``ba`` (b/a), and scalars ``z``, ``c_mean`` (nan when absent)."""
    def get(*names):
        for n in names:
            if n in d and d[n] is not None:
                return d[n]
        return None

    order = np.asarray(get("order", "c"), dtype=np.float64).reshape(-1)
    v = get("area_over_vg", "v_over_vg", "v_c_over_v_g")
    if v is None:
        area = get("area", "v_c")
        r = get("radius") if get("radius") is not None else radius
        v = np.asarray(area, dtype=np.float64) / (np.pi * float(r) ** 2) if area is not None \
            else np.full(order.shape, np.nan)
    ba = get("aspect_ratio", "b_over_a", "ba")
    ba = np.asarray(ba, dtype=np.float64).reshape(-1) if ba is not None else \
        np.full(order.shape, np.nan)
    z = get("z", "z_pruned")
    cm = get("c_mean")
    return {"order": order, "v": np.asarray(v, dtype=np.float64).reshape(-1), "ba": ba,
            "z": float(np.asarray(z)) if z is not None else float("nan"),
            "c_mean": float(np.asarray(cm)) if cm is not None else
            (float(order.mean()) if order.size else float("nan"))}


def _step_index(d: dict, k: int) -> int:
    for n in ("load_step", "index", "step_index"):
        if n in d:
            try:
                return int(np.asarray(d[n]))
            except (TypeError, ValueError):
                pass
    return k


def _pressure(run: RunData, i: int) -> float:
    p = run.steps.get("p")
    if p is None or i >= len(p) or not np.isfinite(p[i]):
        p = run.steps.get("p_ext")
    return float(p[i]) if p is not None and i < len(p) else float("nan")


def _choose_steps(n: int, k: int = 5) -> list[int]:
    if n <= k:
        return list(range(n))
    return sorted(set(np.round(np.linspace(0, n - 1, k)).astype(int).tolist()))


# ----------------------------------------------------------------------------- geometry
def cell_polygons(d: dict, position: np.ndarray, box) -> list[np.ndarray]:
    """Unwrapped polygons (world coords) of a cell dict's member loops (minimum image along
    the loop, starting from the first member's wrapped position)."""
    members = np.asarray(d["members"], dtype=np.int64)
    offs = np.asarray(d["member_offsets"], dtype=np.int64)
    box = np.asarray(box, dtype=np.float64)
    x = np.asarray(position, dtype=np.float64)
    polys = []
    for k in range(len(offs) - 1):
        ids = members[offs[k]:offs[k + 1]]
        p = x[ids]
        dlt = np.diff(p, axis=0)
        dlt -= box * np.round(dlt / box)
        polys.append(np.vstack([p[:1], p[:1] + np.cumsum(dlt, axis=0)]))
    return polys


def ellipse_of_polygon(poly: np.ndarray) -> tuple[np.ndarray, float, float, float]:
    """(centroid, a, b, angle) of the ellipse with the polygon's area and second-moment tensor.

    For a uniform ellipse of semi-axes a >= b the second moment about the centroid is
    ``A a^2 / 4`` along the major axis and ``A b^2 / 4`` along the minor one, so
    ``a = 2 sqrt(lambda_max / A)``, ``b = 2 sqrt(lambda_min / A)``.
    """
    x, y = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cr = x * y1 - x1 * y
    A = cr.sum() / 2
    cx = ((x + x1) * cr).sum() / (6 * A)
    cy = ((y + y1) * cr).sum() / (6 * A)
    X, Y, X1, Y1 = x - cx, y - cy, x1 - cx, y1 - cy
    c2 = X * Y1 - X1 * Y
    Ixx = ((X * X + X * X1 + X1 * X1) * c2).sum() / 12   # ∫ x^2 dA
    Iyy = ((Y * Y + Y * Y1 + Y1 * Y1) * c2).sum() / 12
    Ixy = ((X * Y1 + 2 * X * Y + 2 * X1 * Y1 + X1 * Y) * c2).sum() / 24
    M = np.array([[Ixx, Ixy], [Ixy, Iyy]]) * np.sign(A)
    w, v = np.linalg.eigh(M)
    A = abs(A)
    a, b = 2 * np.sqrt(max(w[1], 0) / A), 2 * np.sqrt(max(w[0], 0) / A)
    ang = float(np.arctan2(v[1, 1], v[0, 1]))
    return np.array([cx, cy]), float(a), float(b), ang


# ----------------------------------------------------------------------------- fits
def size_fits(v: np.ndarray, vmin: float | None = None) -> dict[str, float]:
    """Power law vs exponential for the tail of P(v_c/v_g), v >= vmin (default: the smallest
    cell volume above the triangle, 0.6).  Maximum likelihood: power-law exponent
    ``alpha = 1 + n / Σ ln(v/vmin)`` (continuous, Clauset et al.), exponential rate
    ``lambda = 1 / mean(v - vmin)``; ``loglik_ratio`` = ℓ_pow − ℓ_exp per cell (> 0 favours the
    power law) with the Vuong-normalised ``R_norm``."""
    v = np.asarray(v, dtype=np.float64)
    v = v[np.isfinite(v)]
    vmin = 0.6 if vmin is None else vmin
    t = v[v >= vmin]
    n = t.size
    if n < 5:
        return {"n_tail": int(n), "vmin": vmin, "alpha": float("nan"), "lambda": float("nan"),
                "loglik_ratio": float("nan"), "R_norm": float("nan"), "favoured": "n/a"}
    s = np.log(t / vmin)
    alpha = 1 + n / max(s.sum(), 1e-300)
    lam = 1 / max((t - vmin).mean(), 1e-300)
    lp = np.log((alpha - 1) / vmin) - alpha * s
    le = np.log(lam) - lam * (t - vmin)
    d = lp - le
    r = d.mean()
    sd = d.std()
    rn = r * np.sqrt(n) / sd if sd > 0 else float("nan")
    fav = "power law" if rn > 1.96 else "exponential" if rn < -1.96 else "undecided"
    return {"n_tail": int(n), "vmin": float(vmin), "alpha": float(alpha), "lambda": float(lam),
            "loglik_ratio": float(r), "R_norm": float(rn), "favoured": fav}


def _ellipse_model_curve(c: np.ndarray, beta: float):
    """v_c/v_g of the elliptical-polygon model (taichi_dem.analysis.ellipse_model), or None."""
    try:
        from taichi_dem.analysis import ellipse_model as em
    except ImportError:
        return None
    for name in ("volume_ratio", "v_over_vg", "model_volume", "elliptical_polygon_volume",
                 "cell_volume_ratio", "vc_over_vg"):
        f = getattr(em, name, None)
        if callable(f):
            out = []
            for ci in c:
                try:
                    out.append(float(np.asarray(f(int(ci), float(beta))).reshape(-1)[0]))
                except Exception:
                    out.append(np.nan)
            return np.array(out)
    return None


# ----------------------------------------------------------------------------- figures
def _save(fig, out_dir: str, name: str, pdf: bool) -> list[str]:
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for ext in (("png", "pdf") if pdf else ("png",)):
        p = os.path.join(out_dir, f"{name}.{ext}")
        tmp = p + ".tmp." + ext
        fig.savefig(tmp, dpi=130 if ext == "png" else None, bbox_inches="tight")
        os.replace(tmp, p)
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
    for r in runs:
        p = np.array([_pressure(r, i) for i in range(r.n_steps)])
        ax.semilogx(p, r.steps["e"], "o-", label=r.label)
    ax.set_xlabel("pressure p (N/m)")
    ax.set_ylabel("void ratio e")
    ax.set_title("Fig. 2: e – log p")
    ax.legend()
    return _save(fig, out_dir, "fig02_e_logp", pdf)


def fig4_z_e(runs, out_dir, pdf=True):
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(5, 4))
    for k, r in enumerate(runs):
        col = f"C{k}"
        ax.plot(r.steps["e"], r.steps["z"], "o-", color=col, label=f"{r.label}, all discs")
        if "z_without_rattlers" in r.steps:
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
        ca = [cell_arrays(d, r.radius) for d in r.cells]
        z = np.array([c["z"] for c in ca])
        cm = np.array([c["c_mean"] for c in ca])
        zs.append(z)
        ax.plot(z, cm, "o", color=f"C{k}", label=r.label)
    zall = np.concatenate(zs)
    zall = zall[np.isfinite(zall)]
    if zall.size:
        zz = np.linspace(max(2.2, zall.min() - 0.2), zall.max() + 0.2, 100)
        ax.plot(zz, 2 * zz / (zz - 2), "k-", lw=1, label="c̄ = 2z̄/(z̄ − 2)")
    ax.set_xlabel("mean coordination number z̄ (pruned contact graph)")
    ax.set_ylabel("mean cell order c̄")
    ax.set_title("Fig. 5: c̄ versus z̄")
    ax.legend()
    return _save(fig, out_dir, "fig05_c_z", pdf)


def _per_step(run: RunData, steps=None):
    n = len(run.cells)
    idx = _choose_steps(n) if steps is None else [s for s in steps if s < n]
    return [(i, _step_index(run.cells[i], i), cell_arrays(run.cells[i], run.radius))
            for i in idx]


def fig7_pc(runs, out_dir, pdf=True, steps=None):
    plt = _mpl()
    r = _need_cells(runs)[0]
    fig, ax = plt.subplots(figsize=(5, 4))
    for i, s, ca in _per_step(r, steps):
        c = ca["order"].astype(int)
        if c.size == 0:
            continue
        cs = np.arange(3, c.max() + 1)
        pc = np.array([(c == k).mean() for k in cs])
        m = pc > 0
        ax.semilogy(cs[m], pc[m], "o-", ms=3, label=f"step {s + 1}")
    ax.set_xlabel("cell order c")
    ax.set_ylabel("P(c)")
    ax.set_title(f"Fig. 7: P(c), {r.label}")
    ax.legend(fontsize=8)
    return _save(fig, out_dir, "fig07_pc", pdf)


def _log_pdf(v, nb=20):
    v = v[np.isfinite(v) & (v > 0)]
    if v.size < 2:
        return np.array([]), np.array([])
    edges = np.logspace(np.log10(v.min() * 0.999), np.log10(v.max() * 1.001), nb + 1)
    h, _ = np.histogram(v, edges)
    dens = h / (v.size * np.diff(edges))
    mid = np.sqrt(edges[1:] * edges[:-1])
    m = h > 0
    return mid[m], dens[m]


def fig8_pv(runs, out_dir, pdf=True, steps=None):
    plt = _mpl()
    r = _need_cells(runs)[0]
    fig, ax = plt.subplots(figsize=(5, 4))
    for i, s, ca in _per_step(r, steps):
        x, y = _log_pdf(ca["v"])
        if x.size:
            ax.loglog(x, y, "o-", ms=3, label=f"step {s + 1}")
    xl = ax.get_xlim()
    if np.all(np.isfinite(xl)) and xl[0] > 0:
        xx = np.logspace(np.log10(max(xl[0], 1)), np.log10(xl[1]), 10)
        ax.loglog(xx, 0.5 * xx ** -2.0, "k--", lw=1, label="slope −2")
    ax.set_xlabel("normalised cell volume v_c / v_g")
    ax.set_ylabel("P(v_c / v_g)")
    ax.set_title(f"Fig. 8: P(v_c/v_g), {r.label}")
    ax.legend(fontsize=8)
    return _save(fig, out_dir, "fig08_pv", pdf)


def fig9_c_v(runs, out_dir, pdf=True, betas=(1.0, 0.75, 0.5, 0.3)):
    plt = _mpl()
    r = _need_cells(runs)[0]
    fig, ax = plt.subplots(figsize=(5, 4))
    cmax = 3
    for i, s, ca in _per_step(r, range(len(r.cells))):
        if ca["order"].size:
            ax.plot(ca["order"], ca["v"], ".", ms=2, alpha=0.5, label=f"step {s + 1}")
            cmax = max(cmax, int(ca["order"].max()))
    grid = np.array([3, 4, 5, 6, 7, 8, 10, 12, 14, 17, 20, 25, 30, 40, 50, 65, 80, 100])
    cs = grid[grid <= max(cmax, 4)]      # the model is solved per (c, beta): keep it sparse
    model_drawn = False
    for beta in betas:
        y = _ellipse_model_curve(cs, beta)
        if y is not None:
            ax.plot(cs, y, "k--", lw=1, alpha=0.3 + 0.7 * beta)
            ax.annotate(f"β={beta:g}", (cs[-1], y[-1]), fontsize=7)
            model_drawn = True
    if not model_drawn:
        # the regular polygon (beta = 1) in closed form
        ax.plot(cs, cs / np.tan(np.pi / cs) / np.pi, "k--", lw=1, label="regular polygon")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("cell order c")
    ax.set_ylabel("normalised cell volume v_c / v_g")
    ax.set_title(f"Fig. 9: c vs v_c/v_g, {r.label}; dashed: elliptical polygons")
    ax.legend(fontsize=7, markerscale=4)
    return _save(fig, out_dir, "fig09_c_v", pdf)


def fig11_pba(runs, out_dir, pdf=True, steps=None):
    plt = _mpl()
    r = _need_cells(runs)[0]
    fig, ax = plt.subplots(figsize=(5, 4))
    edges = np.linspace(0, 1, 21)
    for i, s, ca in _per_step(r, steps):
        ba = ca["ba"][np.isfinite(ca["ba"])]
        if ba.size:
            h, _ = np.histogram(ba, edges, density=True)
            ax.plot(0.5 * (edges[1:] + edges[:-1]), h, "o-", ms=3, label=f"step {s + 1}")
    ax.set_xlabel("cell aspect ratio b/a")
    ax.set_ylabel("P(b/a)")
    ax.set_title(f"Fig. 11: P(b/a), {r.label}")
    ax.legend(fontsize=8)
    return _save(fig, out_dir, "fig11_pba", pdf)


def fig12_ba_p(runs, out_dir, pdf=True):
    plt = _mpl()
    runs = _need_cells(runs)
    fig, ax = plt.subplots(figsize=(5, 4))
    # all cells, and cells of order c >= 5 only: triangles (most cells in a cohesive packing)
    # are nearly equilateral whatever the load, so they dominate and mask the trend of the rest
    for k, r in enumerate(runs):
        ps, ms, m5 = [], [], []
        for j, d in enumerate(r.cells):
            s = _step_index(d, j)
            ca = cell_arrays(d, r.radius)
            ps.append(_pressure(r, s))
            ms.append(np.nanmean(ca["ba"]) if ca["ba"].size else np.nan)
            big = ca["order"] >= 5
            m5.append(np.nanmean(ca["ba"][big]) if big.any() else np.nan)
        ax.semilogx(ps, ms, "o-", color=f"C{k}", label=f"{r.label}, all cells")
        ax.semilogx(ps, m5, "s--", color=f"C{k}", label=f"{r.label}, c ≥ 5")
    ax.set_xlabel("pressure p (N/m)")
    ax.set_ylabel("mean cell aspect ratio ⟨b/a⟩")
    ax.set_title("Fig. 12: ⟨b/a⟩ versus p")
    ax.legend()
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
        d = r.cells[i]
        s = _step_index(d, i)
        snap = r.snapshot(s)
        box = np.asarray(snap.state.box)
        polys = cell_polygons(d, snap.state.position, box)
        ca = cell_arrays(d, R)
        val = ca["order"] if color_by == "order" else ca["v"]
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
        ax.set_title(f"step {s + 1}, p = {_pressure(r, s):.3g} N/m")
        fig.colorbar(pc, ax=ax, shrink=0.8,
                     label="cell order c" if color_by == "order" else "v_c / v_g")
    fig.suptitle(f"Fig. 6: cell structure, {r.label}")
    return _save(fig, out_dir, "fig06_cells", pdf)


def fig10_ellipses(runs, out_dir, pdf=True, orders=(4, 6, 8, 12, 20, 40)):
    """A few actual cells (last step with cells) with their second-moment ellipses."""
    plt = _mpl()
    from matplotlib.patches import Ellipse, Polygon
    r = _need_cells(runs)[0]
    i = len(r.cells) - 1
    d = r.cells[i]
    s = _step_index(d, i)
    snap = r.snapshot(s)
    polys = cell_polygons(d, snap.state.position, snap.state.box)
    ca = cell_arrays(d, r.radius)
    chosen = []
    for c in orders:
        ks = np.flatnonzero(ca["order"] >= c)
        if ks.size:
            k = ks[np.argmin(ca["order"][ks])]
            if k not in chosen:
                chosen.append(int(k))
    if not chosen:
        chosen = list(range(min(len(polys), 4)))
    fig, axes = plt.subplots(1, max(1, len(chosen)), figsize=(2.6 * max(1, len(chosen)), 2.9),
                             squeeze=False)
    for ax, k in zip(axes[0], chosen):
        p = polys[k]
        c, a, b, ang = ellipse_of_polygon(p)
        ax.add_patch(Polygon(p, closed=True, fc="0.85", ec="k", lw=1))
        ax.plot(p[:, 0], p[:, 1], "k.", ms=4)
        ax.add_patch(Ellipse(c, 2 * a, 2 * b, angle=np.degrees(ang), fc="none", ec="r",
                             ls="--", lw=1.2))
        lo, hi = p.min(axis=0), p.max(axis=0)
        m = 0.15 * (hi - lo).max() + r.radius
        ax.set_xlim(lo[0] - m, hi[0] + m)
        ax.set_ylim(lo[1] - m, hi[1] + m)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"c = {int(ca['order'][k])}, b/a = {b / a:.2f}", fontsize=9)
    fig.suptitle(f"Fig. 10: cells and their ellipses (step {s + 1}, {r.label}; dashed red: "
                 "ellipse with the same second-moment tensor)", fontsize=9)
    return _save(fig, out_dir, "fig10_ellipses", pdf)


def fig3_frames(runs, out_dir, pdf=False, steps=None, size=900):
    """Force-chain frames (render.py) for chosen load steps, as one tiled PNG per step."""
    from taichi_dem.pictures.render import render_snapshot, write_png
    r = runs[0]
    n = r.n_steps
    idx = _choose_steps(n, 4) if steps is None else [s for s in steps if s < n]
    paths = []
    for i in idx:
        img = render_snapshot(r.snapshot(i), r.radius, size=size,
                              caption=f"step {i + 1}, {r.label}")
        p = os.path.join(out_dir, f"fig03_forces_step{i + 1:02d}.png")
        os.makedirs(out_dir, exist_ok=True)
        paths.append(write_png(p, img))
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
    import argparse
    ap = argparse.ArgumentParser(description="The paper's figures from run files")
    ap.add_argument("run_files", nargs="+")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--no-pdf", action="store_true")
    ap.add_argument("--only", nargs="*", default=None, choices=list(FIGURES))
    a = ap.parse_args(argv)
    res = make_figures(a.run_files, a.out, pdf=not a.no_pdf, which=a.only,
                       log=lambda m: print(m, file=sys.stderr))
    for k, v in res.items():
        print(k, " ".join(v))
    return 0 if res else 1
