"""Cell shape (paper Figs. 10-12): mean b/a at fixed cell order, and a second shape estimator,
the ellipse through a cell's vertices, beside the area second-moment tensor of
``analysis.cells`` (b/a = sqrt(lambda_min/lambda_max) of the polygon's area tensor).

Vertex ellipse (the ellipses the paper's Fig. 10 draws around cells). For a cell of order c with
vertices p_1..p_c (unwrapped disc centres, m):

* c >= 5: the direct least-squares ellipse fit (Fitzgibbon, Pilu & Fisher 1999, in the
  numerically stable form of Halir & Flusser 1998): the conic A x^2 + B xy + C y^2 + D x + E y
  + F = 0 minimising sum_k (conic(p_k))^2 subject to 4AC - B^2 = 1. It has zero residual, so it
  passes exactly through the vertices, whenever they lie on one ellipse (five points fix a
  conic): the c-gon inscribed in an ellipse gets that ellipse back.
* c = 3, 4, or c >= 5 when the vertices' best conic is not an ellipse (the unconstrained
  least-squares conic, Bookstein normalisation A^2 + B^2/2 + C^2 = 1, Euclidean invariant, is a
  hyperbola or parabola: a jagged, non-convex loop, or a pentagon on a hyperbola, whose forced
  ellipse fit would not pass through its vertices and can be arbitrarily elongated): the ellipse
  of the vertex covariance S = (1/c) sum (p_k - m)(p_k - m)^T, {p : (p - m)^T S^-1 (p - m) = 2},
  semi-axes sqrt(2 eig S). The vertices of a regular c-gon of circumradius rho have S = rho^2/2 I,
  and S transforms as the points do, so for every affine image of a regular polygon this is the
  circumscribed ellipse; for a triangle (any triangle is one) it is the Steiner circumellipse,
  the smallest-area ellipse through its three vertices.

Both are exact for affine images of regular polygons (b/a = the affine axis ratio, any c), and
for c >= 5 also for any polygon inscribed in an ellipse. Coordinates are centred and scaled per
cell before fitting. Cells are processed in groups of equal order, vectorised within a group.

Measured caveat (jittered-lattice test packings of ``analysis.packings``): most pentagons there
are three merged triangles, a trapezoid with three discs in a row on its long side. The only
ellipse through those five vertices is flat and long (a ~ 1.5x the cell's length, b/a ~ 0.25
against ~0.58 from the area tensor), stable under 1 % R vertex noise: the cell is not
ellipse-like, which is what the elliptical-polygon model of Fig. 9 assumes. ``min_conic_order``
(default 5) moves the conic fit to higher orders (6 or 7 gives such cells the covariance ellipse).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from taichi_dem.geometry import minimum_image, wrap

__all__ = ["OrderBins", "VertexEllipses", "ba_by_order", "cell_vertices", "vertex_ellipses",
           "cell_ellipses", "DEFAULT_ORDER_BINS"]

DEFAULT_ORDER_BINS = ((3, 3), (4, 4), (5, 5), (6, 6), (7, 9), (10, None))


@dataclass(frozen=True)
class OrderBins:
    """Mean b/a per bin of cell order. label (K,) e.g. "3", "7-9", ">=10"; lo, hi (K,) int
    inclusive order bounds (hi = -1: open bin); count (K,) cells per bin; mean (K,) b/a, nan for
    an empty bin; sem (K,) standard error std/sqrt(count) (ddof 1), nan below 2 cells;
    n_unbinned cells whose order lies in no bin."""

    label: tuple[str, ...]
    lo: np.ndarray
    hi: np.ndarray
    count: np.ndarray
    mean: np.ndarray
    sem: np.ndarray
    n_unbinned: int


@dataclass(frozen=True)
class VertexEllipses:
    """Vertex ellipse per cell (module docstring), arrays of F cells: a, b (F,) semi-axes in m,
    a >= b; aspect_ratio (F,) = b/a in (0, 1]; orientation (F,) rad in [0, pi), angle of the long
    axis from +x (arbitrary when a = b); centre (F, 2) m; conic (F,) bool, True where the conic
    fit (c >= min_conic_order) was used, False for the vertex-covariance ellipse."""

    a: np.ndarray
    b: np.ndarray
    aspect_ratio: np.ndarray
    orientation: np.ndarray
    centre: np.ndarray
    conic: np.ndarray


# ----------------------------------------------------------------------------- b/a by order
def _check_bins(bins) -> list[tuple[int, int | None]]:
    out = []
    for k, b in enumerate(bins):
        try:
            lo, hi = b
        except (TypeError, ValueError):
            raise ValueError(f"bins[{k}]: {b!r}; expected a pair (lo, hi) of orders, hi None for open") from None
        if int(lo) != lo or lo < 1 or (hi is not None and (int(hi) != hi or hi < lo)):
            raise ValueError(f"bins[{k}]: {b!r}; lo must be an integer >= 1 and hi an integer >= lo or None")
        if out and (out[-1][1] is None or lo <= out[-1][1]):
            raise ValueError(f"bins[{k}]: {b!r}; bins must be increasing and non-overlapping "
                             f"(previous {out[-1]!r}), only the last may be open")
        out.append((int(lo), None if hi is None else int(hi)))
    if not out:
        raise ValueError("bins: empty; give at least one (lo, hi) pair")
    return out


def ba_by_order(order, aspect_ratio, bins=DEFAULT_ORDER_BINS) -> OrderBins:
    """Mean aspect ratio b/a of the cells in each order bin (paper Fig. 12 at fixed order).

    order: (F,) integer cell orders c; aspect_ratio: (F,) b/a in [0, 1] of the same cells (either
    estimator); bins: increasing, non-overlapping inclusive (lo, hi) order ranges, hi None for an
    open last bin (default 3, 4, 5, 6, 7-9, >=10). Raises ValueError for bad input.
    """
    o = np.asarray(order)
    r = np.asarray(aspect_ratio, dtype=np.float64)
    if o.ndim != 1 or r.shape != o.shape:
        raise ValueError(f"order, aspect_ratio: shapes {o.shape}, {r.shape}; expected equal (F,)")
    if o.size and (o.dtype.kind not in "iu" and not np.all(np.mod(o, 1) == 0)):
        raise ValueError(f"order: dtype {o.dtype} with non-integer values; cell orders are integers")
    bad = ~(np.isfinite(r) & (r >= 0) & (r <= 1))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"aspect_ratio: entry {i} is {r[i]!r}; b/a must lie in [0, 1]")
    o = o.astype(np.int64)
    spec = _check_bins(bins)
    labels, lo, hi, cnt, mean, sem = [], [], [], [], [], []
    binned = np.zeros(o.size, dtype=bool)
    for a, b in spec:
        sel = (o >= a) & ((o <= b) if b is not None else True)
        binned |= sel
        v = r[sel]
        labels.append(str(a) if a == b else (f">={a}" if b is None else f"{a}-{b}"))
        lo.append(a)
        hi.append(-1 if b is None else b)
        cnt.append(v.size)
        mean.append(v.mean() if v.size else np.nan)
        sem.append(v.std(ddof=1) / np.sqrt(v.size) if v.size > 1 else np.nan)
    return OrderBins(label=tuple(labels), lo=np.array(lo, np.int64), hi=np.array(hi, np.int64),
                     count=np.array(cnt, np.int64), mean=np.array(mean), sem=np.array(sem),
                     n_unbinned=int(np.count_nonzero(~binned)))


# ----------------------------------------------------------------------------- vertices
def _check_offsets(offsets, n_vertices: int) -> np.ndarray:
    off = np.asarray(offsets)
    if off.ndim != 1 or off.size < 1 or off.dtype.kind not in "iu":
        raise ValueError(f"member_offsets: shape {off.shape}, dtype {off.dtype}; expected (F+1,) integers")
    off = off.astype(np.int64)
    order = np.diff(off)
    if off[0] != 0 or off[-1] != n_vertices:
        raise ValueError(f"member_offsets: runs from {off[0]} to {off[-1]}; expected 0 to {n_vertices}")
    if np.any(order < 3):
        k = int(np.flatnonzero(order < 3)[0])
        raise ValueError(f"member_offsets: cell {k} has {order[k]} vertices; a cell has at least 3")
    return off


def _groups(offsets: np.ndarray):
    """(order c, cell ids (G,), vertex index matrix (G, c)) per distinct cell order."""
    order = np.diff(offsets)
    for c in np.unique(order):
        cells = np.flatnonzero(order == c)
        yield int(c), cells, offsets[cells][:, None] + np.arange(c)


def cell_vertices(position, box, members, member_offsets) -> np.ndarray:
    """Unwrapped vertex coordinates (S, 2) m of every cell, flat like ``members``.

    position: (N, 2) disc centres m; box (2,) m; members (S,) disc ids of the cells in loop
    order, cell k = members[member_offsets[k]:member_offsets[k+1]] (``CellResult`` layout). Each
    cell's first vertex keeps its wrapped position, the next ones follow by minimum-image steps:
    the same numbers as ``geometry.unwrap_loop`` on each cell's positions, all cells at once.
    """
    x = np.asarray(position, dtype=np.float64)
    b = np.asarray(box, dtype=np.float64)
    m = np.asarray(members)
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"position: shape {x.shape}; expected (N, 2) disc centres in m")
    if b.shape != (2,) or not np.all(b > 0):
        raise ValueError(f"box: {b.tolist()}; expected (Lx, Ly) > 0 in m")
    if m.ndim != 1 or (m.size and (m.dtype.kind not in "iu" or m.min() < 0 or m.max() >= x.shape[0])):
        raise ValueError(f"members: expected (S,) integer disc ids in [0, {x.shape[0]}), got shape "
                         f"{m.shape} dtype {m.dtype}")
    off = _check_offsets(member_offsets, m.size)
    out = np.empty((m.size, 2))
    for _, _, idx in _groups(off):
        p = x[m[idx]]                                              # (G, c, 2)
        steps = minimum_image(np.diff(p, axis=1), b)
        out[idx] = np.concatenate([p[:, :1], p[:, :1] + np.cumsum(steps, axis=1)], axis=1)
    return out


# ----------------------------------------------------------------------------- ellipses
_C1_INV = np.array([[0.0, 0.0, 0.5], [0.0, -1.0, 0.0], [0.5, 0.0, 0.0]])   # of the 4AC - B^2 form
_BOOKSTEIN = np.array([1.0, np.sqrt(0.5), 1.0])                             # A^2 + B^2/2 + C^2


def _covariance_ellipse(u: np.ndarray):
    """Semi-axes (G,), (G,), long-axis angle (G,) of the vertex-covariance ellipse of centred
    points u (G, c, 2)."""
    sxx, syy, sxy = (np.mean(u[..., 0] ** 2, 1), np.mean(u[..., 1] ** 2, 1),
                     np.mean(u[..., 0] * u[..., 1], 1))
    mid, rad = 0.5 * (sxx + syy), np.hypot(0.5 * (sxx - syy), sxy)
    return (np.sqrt(2.0 * (mid + rad)), np.sqrt(2.0 * np.maximum(mid - rad, 0.0)),
            0.5 * np.arctan2(2.0 * sxy, sxx - syy))


def _conic_ellipse(u: np.ndarray):
    """Halir-Flusser direct ellipse fit of centred, scaled points u (G, c, 2), c >= 5.

    Returns a, b (G,), long-axis angle (G,), centre (G, 2) and ok (G,) bool: the vertices' best
    (Bookstein) conic is an ellipse and the fitted ellipse is real and finite.
    """
    x, y = u[..., 0], u[..., 1]
    d1 = np.stack([x * x, x * y, y * y], -1)
    d2 = np.stack([x, y, np.ones_like(x)], -1)
    s1, s2, s3 = (np.einsum("gki,gkj->gij", d1, d1), np.einsum("gki,gkj->gij", d1, d2),
                  np.einsum("gki,gkj->gij", d2, d2))
    t = -np.linalg.solve(s3, np.swapaxes(s2, 1, 2))               # (D, E, F) = t (A, B, C)
    m = s1 + s2 @ t                                               # reduced scatter, symmetric psd
    m = 0.5 * (m + np.swapaxes(m, 1, 2))
    bk = m / _BOOKSTEIN[None, :, None] / _BOOKSTEIN[None, None, :]
    v_bk = np.linalg.eigh(bk)[1][..., 0] / _BOOKSTEIN            # best conic under Bookstein
    is_ellipse = v_bk[:, 1] ** 2 - 4.0 * v_bk[:, 0] * v_bk[:, 2] < 0
    lam, vec = np.linalg.eig(_C1_INV @ m)                          # (G, 3), (G, 3, 3)
    cond = 4.0 * vec.real[:, 0] * vec.real[:, 2] - vec.real[:, 1] ** 2
    usable = (np.abs(lam.imag) <= 1e-12 * (1.0 + np.abs(lam.real))) & (cond > 0)
    pick = np.argmin(np.where(usable, np.abs(lam.real), np.inf), axis=1)
    a1 = np.take_along_axis(vec.real, pick[:, None, None], 2)[..., 0]   # (G, 3) = (A, B, C)
    a2 = (t @ a1[..., None])[..., 0]                               # (D, E, F)
    sgn = np.sign(a1[:, 0] + a1[:, 2])[:, None]                    # make (A B/2; B/2 C) pos. def.
    a1, a2 = a1 * sgn, a2 * sgn
    qa, qb, qc = a1[:, 0], a1[:, 1], a1[:, 2]
    det = 4.0 * qa * qc - qb * qb
    cx = (qb * a2[:, 1] - 2.0 * qc * a2[:, 0]) / det
    cy = (qb * a2[:, 0] - 2.0 * qa * a2[:, 1]) / det
    f0 = a2[:, 2] + 0.5 * (a2[:, 0] * cx + a2[:, 1] * cy)         # conic value at the centre
    mid, rad = 0.5 * (qa + qc), np.hypot(0.5 * (qa - qc), 0.5 * qb)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.sqrt(-f0 / (mid - rad))
        b = np.sqrt(-f0 / (mid + rad))
    theta = 0.5 * np.arctan2(qb, qa - qc) + 0.5 * np.pi           # eigvec of the smaller eigenvalue
    ok = is_ellipse & usable.any(axis=1) & (mid - rad > 0) & (f0 < 0) & np.isfinite(a) & np.isfinite(b)
    return a, b, theta, np.stack([cx, cy], -1), ok


def vertex_ellipses(vertices, offsets, min_conic_order: int = 5) -> VertexEllipses:
    """Vertex ellipse (module docstring) of each cell.

    vertices: (S, 2) unwrapped vertex coordinates in m (:func:`cell_vertices`), cell k owns
    vertices[offsets[k]:offsets[k+1]]; offsets: (F+1,) integers from 0 to S, >= 3 vertices per
    cell; min_conic_order: lowest order given the conic fit (integer >= 5). The centre is in the
    frame of the given vertices. Raises ValueError for bad input or a cell whose vertices are
    collinear.
    """
    if int(min_conic_order) != min_conic_order or min_conic_order < 5:
        raise ValueError(f"min_conic_order: {min_conic_order!r}; must be an integer >= 5 (five points fix a conic)")
    p = np.asarray(vertices, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or not np.all(np.isfinite(p)):
        raise ValueError(f"vertices: shape {p.shape}; expected (S, 2) finite coordinates in m")
    off = _check_offsets(offsets, p.shape[0])
    f = off.size - 1
    a, b, theta = np.empty(f), np.empty(f), np.empty(f)
    centre, conic = np.empty((f, 2)), np.zeros(f, dtype=bool)
    for c, cells, idx in _groups(off):
        q = p[idx]                                                 # (G, c, 2)
        mean = q.mean(axis=1)
        scale = np.sqrt(np.mean(np.sum((q - mean[:, None]) ** 2, -1), 1))
        u = (q - mean[:, None]) / np.where(scale > 0, scale, 1.0)[:, None, None]
        ga, gb, gt = _covariance_ellipse(u)
        flat = ~(gb > 1e-7 * ga)
        if flat.any():
            k = int(cells[np.flatnonzero(flat)[0]])
            raise ValueError(f"vertices: cell {k} ({c} vertices) is collinear to rounding; no ellipse")
        gc = np.zeros((cells.size, 2))
        if c >= min_conic_order:
            ca, cb, ct, cc, ok = _conic_ellipse(u)
            ga, gb, gt, gc = (np.where(ok, ca, ga), np.where(ok, cb, gb), np.where(ok, ct, gt),
                              np.where(ok[:, None], cc, gc))
            conic[cells] = ok
        a[cells], b[cells] = ga * scale, gb * scale
        theta[cells] = gt
        centre[cells] = mean + gc * scale[:, None]
    theta = np.mod(theta, np.pi)
    theta[theta >= np.pi] = 0.0                                    # mod of -tiny rounds up to pi
    return VertexEllipses(a=a, b=b, aspect_ratio=b / a, orientation=theta, centre=centre, conic=conic)


def cell_ellipses(position, box, members, member_offsets, min_conic_order: int = 5) -> VertexEllipses:
    """Vertex ellipses of the cells of a snapshot (``CellResult.members``/``member_offsets``),
    centres wrapped into the box [0, Lx) x [0, Ly). Arguments as :func:`cell_vertices` and
    :func:`vertex_ellipses`."""
    e = vertex_ellipses(cell_vertices(position, box, members, member_offsets), member_offsets,
                        min_conic_order)
    c = wrap(e.centre, box)
    c[c >= np.asarray(box, dtype=np.float64)] = 0.0                # mod can round up to exactly L
    return VertexEllipses(a=e.a, b=e.b, aspect_ratio=e.aspect_ratio, orientation=e.orientation,
                          centre=c, conic=e.conic)
