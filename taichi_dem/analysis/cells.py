"""Granular cells: faces of the contact graph of a doubly periodic disc packing (pure numpy/scipy).

A *cell* is the smallest loop of discs in contact (paper §3; docs/physics.md §5, "Cells"). The contact
graph (edges join the centres of touching discs) is embedded on the torus of the periodic box
by its rotation system: around every disc the contacts are ordered by the angle of the
minimum-image branch vector, and a face is traced by always turning to the next edge in that
order. Everything is vectorised: the half-edge ``next`` permutation is built with one
``lexsort``, its cycles are labelled with ``scipy.sparse.csgraph.connected_components`` and the
unwrapped vertex coordinates along each cycle are obtained by pointer jumping (O(H log c)).

Rule for faces that are not discs (documented in :func:`find_cells`):

1. Prune: discs with fewer than two contacts are removed repeatedly (rattlers, dangling chains).
2. The pruned graph may have several connected components. Cells are taken from the *main*
   component only (the one with most discs; ties -> the one holding the lowest disc id). The
   other components are *floating clusters*: their discs and faces are excluded and counted in
   ``non_disc_faces["floating_faces"]`` / ``["floating_components"]`` / ``["floating_discs"]``.
   The main-component cell around a floating cluster (the void that holds it) is a genuine face
   of the main graph and is kept, flagged per cell by ``encloses_floating`` and counted in
   ``non_disc_faces["enclosing"]``.
3. A face walk of the main component whose minimum-image edge vectors sum to a nonzero lattice
   vector wraps around the box (the network does not percolate in that direction); a walk with
   zero winding but negative signed area is the outer boundary of a contractible network. Both
   are not discs: they are excluded from the per-cell arrays and counted in
   ``non_disc_faces["wrapping"]`` and ``["outer"]``. ``F`` and ``euler`` still count them (all
   face walks), so ``euler != 0`` whenever the embedding is not cellular.

For a main component whose faces are all discs, ``V - E + F = 0`` and ``c_mean = 2 z/(z - 2)``
hold exactly (paper eq. 2) and the cell areas tile the box (``area_residual`` ~ 1e-16 * box).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from taichi_dem.geometry import minimum_image, unwrap_loop

__all__ = ["CellResult", "find_cells", "validate_inputs", "as_pairs", "polygon_shape", "cell_polygons",
           "mean_order_of_z", "prune"]


@dataclass
class CellResult:
    """Cells of one snapshot. Per-cell arrays have one entry per cell, in the same order.

    Per cell (F_c = number of cells):
      order (F_c,) int64           cell order c = number of boundary half-edges (discs on the loop,
                                   a disc visited twice by the loop is counted twice)
      area (F_c,) float64          polygon area v_c, m^2 (shoelace on unwrapped coordinates)
      centroid (F_c, 2)            polygon centroid, m, wrapped into [0, Lx) x [0, Ly)
      second_moment (F_c, 2, 2)    area second-moment tensor about the centroid, m^4
      aspect_ratio (F_c,)          b/a = sqrt(lambda_min / lambda_max) of second_moment, in (0, 1];
                                   exact for affine images of regular polygons (1 for regular
                                   ones). Bias for equal-sided c-gons inscribed in an ellipse of
                                   aspect beta: b/a - beta < +8 % of beta for c >= 6, beta >= 0.5
                                   (+2 % for c >= 12); c = 3 is always 1 (equilateral)
      orientation (F_c,)           angle of the long axis, rad, in [0, pi)
      encloses_floating (F_c,) bool  cell is a void holding a floating cluster
      members (sum order,) int64   disc ids along each loop (counter-clockwise), flat
      member_offsets (F_c+1,)      cell k owns members[member_offsets[k]:member_offsets[k+1]]
    Per snapshot: V, E (discs and contacts of the main pruned component), F (face walks of it,
    non-disc ones included), z = 2E/V, z_all = 2 M / N (unpruned, all discs), rattler_fraction
    (fraction of discs removed by pruning), c_mean (mean order over cells), euler = V - E + F,
    area_residual = sum(area) - Lx*Ly (m^2), non_disc_faces (counts, see module docstring).
    """

    order: np.ndarray
    area: np.ndarray
    centroid: np.ndarray
    second_moment: np.ndarray
    aspect_ratio: np.ndarray
    orientation: np.ndarray
    encloses_floating: np.ndarray
    members: np.ndarray
    member_offsets: np.ndarray
    V: int
    E: int
    F: int
    z: float
    z_all: float
    rattler_fraction: float
    c_mean: float
    euler: int
    area_residual: float
    non_disc_faces: dict = field(default_factory=dict)
    box: np.ndarray = field(default_factory=lambda: np.zeros(2))
    radius: float | None = None
    n_discs: int = 0
    main_component: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    @property
    def n_cells(self) -> int:
        """Number of cells (disc faces of the main component)."""
        return int(self.order.size)

    @property
    def area_over_vg(self) -> np.ndarray:
        """v_c / v_g with v_g = pi R^2 (needs ``radius``), shape (F_c,)."""
        if self.radius is None:
            raise ValueError("radius: None; pass radius= to find_cells to normalise areas by pi R^2")
        return self.area / (np.pi * self.radius**2)

    def cell_members(self, k: int) -> np.ndarray:
        """Disc ids of cell ``k`` in loop order, shape (order[k],)."""
        return self.members[self.member_offsets[k]:self.member_offsets[k + 1]]

    def summary(self) -> dict:
        """Per-snapshot scalars as plain Python ints/floats (JSON and HDF5-attribute friendly)."""
        box_area = float(self.box[0] * self.box[1])
        nd = {k: int(v) for k, v in self.non_disc_faces.items()}
        out = {
            "n_discs": int(self.n_discs), "n_cells": self.n_cells,
            "V": int(self.V), "E": int(self.E), "F": int(self.F),
            "z": float(self.z), "z_all": float(self.z_all),
            "rattler_fraction": float(self.rattler_fraction),
            "c_mean": float(self.c_mean), "euler": int(self.euler),
            "area_residual": float(self.area_residual),
            "area_residual_rel": float(self.area_residual / box_area) if box_area > 0 else 0.0,
            "non_disc_faces": int(nd.get("wrapping", 0) + nd.get("outer", 0) + nd.get("floating_faces", 0)),
        }
        out.update({f"non_disc_{k}": v for k, v in nd.items()})
        return out


# ----------------------------------------------------------------------------- validation
def _as_box(box) -> np.ndarray:
    b = np.asarray(box, dtype=np.float64)
    if b.shape != (2,):
        raise ValueError(f"box: shape {b.shape}; expected (2,) = (Lx, Ly) in m")
    if not np.all(np.isfinite(b)) or np.any(b <= 0):
        raise ValueError(f"box: {b.tolist()}; both lengths must be finite and > 0 (m)")
    return b


def _as_position(position, box: np.ndarray) -> np.ndarray:
    x = np.asarray(position, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"position: shape {x.shape}; expected (N, 2) disc centres in m")
    bad = ~np.isfinite(x).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"position: row {i} is {x[i].tolist()}; all coordinates must be finite")
    out = (x < 0) | (x > box)
    if out.any():
        i = int(np.flatnonzero(out.any(axis=1))[0])
        raise ValueError(f"position: row {i} is {x[i].tolist()}, outside the box [0, {box[0]}] x [0, {box[1]}]; "
                         "wrap positions into the periodic box first")
    return x


def as_pairs(pairs, n: int) -> np.ndarray:
    """Validated contact pairs (M, 2) int64 sorted within each row (i < j) among n discs:
    integer ids in [0, n), no self pair, each contact once ((i, j) and (j, i) are the same);
    ValueError naming the first offending row otherwise."""
    p = np.asarray(pairs)
    if p.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"pairs: shape {p.shape}; expected (M, 2) disc index pairs")
    if not np.issubdtype(p.dtype, np.integer):
        raise ValueError(f"pairs: dtype {p.dtype}; expected an integer array of disc indices")
    p = p.astype(np.int64)
    oor = (p < 0) | (p >= n)
    if oor.any():
        k = int(np.flatnonzero(oor.any(axis=1))[0])
        raise ValueError(f"pairs: row {k} is {p[k].tolist()}; indices must lie in [0, {n - 1}] (N = {n} discs)")
    self_ = p[:, 0] == p[:, 1]
    if self_.any():
        k = int(np.flatnonzero(self_)[0])
        raise ValueError(f"pairs: row {k} is {p[k].tolist()}, a self pair; a disc cannot touch itself")
    key = np.sort(p, axis=1)
    code = key[:, 0] * n + key[:, 1]
    order = np.argsort(code, kind="stable")
    dup = np.flatnonzero(code[order][1:] == code[order][:-1])
    if dup.size:
        a, b = int(order[dup[0]]), int(order[dup[0] + 1])
        raise ValueError(f"pairs: rows {a} {p[a].tolist()} and {b} {p[b].tolist()} are the same contact "
                         "((i, j) and (j, i) count as duplicates); list each contact once")
    return key


def _as_radius(radius) -> float | None:
    if radius is None:
        return None
    r = float(radius)
    if not np.isfinite(r) or r <= 0:
        raise ValueError(f"radius: {radius!r}; must be a finite number > 0 (m) or None")
    return r


def validate_inputs(position, box, pairs, radius=None):
    """Check and convert the inputs of :func:`find_cells`.

    Returns (position (N,2) float64, box (2,) float64, pairs (M,2) int64 with i < j, radius).
    Raises ValueError naming the argument, the bad value and what is allowed.
    """
    b = _as_box(box)
    x = _as_position(position, b)
    return x, b, as_pairs(pairs, x.shape[0]), _as_radius(radius)


# ----------------------------------------------------------------------------- graph steps
def prune(pairs: np.ndarray, n: int) -> np.ndarray:
    """Boolean mask (M,) of contacts kept after removing discs of degree < 2 repeatedly.

    One vectorised pass per pruning generation (bounded by the longest dangling chain).
    """
    keep = np.ones(pairs.shape[0], dtype=bool)
    while True:
        deg = np.bincount(pairs[keep].ravel(), minlength=n)
        drop = keep & ((deg[pairs[:, 0]] < 2) | (deg[pairs[:, 1]] < 2))
        if not drop.any():
            return keep
        keep &= ~drop


def _components(pairs: np.ndarray, n: int) -> np.ndarray:
    """Connected-component label per disc (N,) of the graph with edges ``pairs``."""
    g = coo_matrix((np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[1]


def _half_edges(pairs: np.ndarray, x: np.ndarray, box: np.ndarray):
    """Half-edges h = 0..2E-1: h < E is a->b of edge h, h >= E is b->a; twin(h) = (h + E) % 2E.

    Returns origin (H,), target (H,), branch d (H,2) minimum image (twin branch is exactly -d)
    and the ``next`` permutation (H,) of the face traversal.
    """
    e = pairs.shape[0]
    d_e = minimum_image(x[pairs[:, 1]] - x[pairs[:, 0]], box)
    origin = np.concatenate([pairs[:, 0], pairs[:, 1]])
    target = np.concatenate([pairs[:, 1], pairs[:, 0]])
    d = np.concatenate([d_e, -d_e])
    # rotation system: half-edges sorted by (origin, angle of branch vector), counter-clockwise
    # one float sort key origin + angle fraction in [0, 1): cheaper than lexsort; the ~2e-10 rad
    # resolution left at 1e5 discs is far below the angle between two touching neighbours
    angle = np.arctan2(d[:, 1], d[:, 0])
    srt = np.argsort(origin + (angle + np.pi) * (0.999999 / (2 * np.pi)), kind="stable")
    pos = np.empty_like(srt)
    pos[srt] = np.arange(srt.size)
    deg = np.bincount(origin, minlength=x.shape[0])
    start = np.concatenate([[0], np.cumsum(deg)[:-1]])
    # arriving at v along u->v, leave along the edge preceding v->u in v's CCW order (next
    # clockwise): the face lies on the left and is traversed counter-clockwise (positive area).
    twin = np.concatenate([np.arange(e, 2 * e), np.arange(e)])
    v = target
    p_twin = pos[twin]
    nxt = srt[start[v] + (p_twin - start[v] - 1) % deg[v]]
    return origin, target, d, nxt


def _face_labels(nxt: np.ndarray) -> tuple[int, np.ndarray]:
    """Cycles of the permutation ``nxt``: (number of cycles, label per half-edge (H,))."""
    h = nxt.size
    g = coo_matrix((np.ones(h, dtype=np.int8), (np.arange(h), nxt)), shape=(h, h))
    return connected_components(g, directed=True, connection="weak")


def _unwrap_cycles(nxt: np.ndarray, label: np.ndarray, n_faces: int, d: np.ndarray):
    """Pointer jumping along each cycle towards its root (lowest half-edge id of the cycle).

    Returns root (F,) half-edge id per cycle, rel (H,2) unwrapped origin of every half-edge
    relative to its root's origin (m; exact for non-wrapping cycles), steps (H,) number of
    half-edges from the root to h along the cycle, and winding (F,2) = sum of d per cycle (m).
    """
    h = nxt.size
    srt = np.argsort(label, kind="stable")
    first = np.ones(h, dtype=bool)
    first[1:] = label[srt][1:] != label[srt][:-1]
    root = srt[first]                      # label order == np.unique(label) order
    is_root = np.zeros(h, dtype=bool)
    is_root[root] = True
    ptr = np.where(is_root, np.arange(h), nxt)
    w = np.where(is_root[:, None], 0.0, d)          # forward sum of d from h up to its root
    cnt = np.where(is_root, 0, 1).astype(np.int64)  # forward count
    while True:
        nxt_ptr = ptr[ptr]
        if np.array_equal(nxt_ptr, ptr):
            break
        w = w + w[ptr]
        cnt = cnt + cnt[ptr]
        ptr = nxt_ptr
    winding = np.stack([np.bincount(label, d[:, k], minlength=n_faces) for k in range(2)], axis=1)
    size = np.bincount(label, minlength=n_faces)
    # going forward from h to the root accumulates P_root(end) - P_h = winding - P_h; for a
    # closed (non-wrapping) cycle winding = 0, so P_h = -w (and exactly 0 at the root)
    rel = -w
    steps = (size[label] - cnt) % size[label]
    return root, rel, steps, winding


def _polygon_moments(label: np.ndarray, n_faces: int, rel: np.ndarray, d: np.ndarray):
    """Area (F,), first moments (F,2) and second moments (F,3) = (Ixx, Iyy, Ixy) about the root.

    Standard per-edge polygon integrals (shoelace and its moments) with P_k = rel, P_k+1 = rel + d.
    """
    x0, y0 = rel[:, 0], rel[:, 1]
    x1, y1 = x0 + d[:, 0], y0 + d[:, 1]
    cr = x0 * y1 - x1 * y0

    def s(v):
        return np.bincount(label, v, minlength=n_faces)

    area = 0.5 * s(cr)
    first = np.stack([s(cr * (x0 + x1)) / 6.0, s(cr * (y0 + y1)) / 6.0], axis=1)
    ixx = s(cr * (x0 * x0 + x0 * x1 + x1 * x1)) / 12.0
    iyy = s(cr * (y0 * y0 + y0 * y1 + y1 * y1)) / 12.0
    ixy = s(cr * (x0 * y1 + 2 * x0 * y0 + 2 * x1 * y1 + x1 * y0)) / 24.0
    return area, first, np.stack([ixx, iyy, ixy], axis=1)


def _shape(area, first, second):
    """Centroid offset (F,2), central tensor (F,2,2), aspect ratio b/a (F,), orientation (F,) and
    the largest eigenvalue lambda_max (F,) of the central tensor (m^4)."""
    c = first / area[:, None]
    jxx = second[:, 0] - area * c[:, 0] ** 2
    jyy = second[:, 1] - area * c[:, 1] ** 2
    jxy = second[:, 2] - area * c[:, 0] * c[:, 1]
    tensor = np.stack([np.stack([jxx, jxy], -1), np.stack([jxy, jyy], -1)], -2)
    mean = 0.5 * (jxx + jyy)
    rad = np.hypot(0.5 * (jxx - jyy), jxy)
    lmax, lmin = mean + rad, np.maximum(mean - rad, 0.0)
    ratio = np.sqrt(lmin / lmax)
    theta = np.mod(0.5 * np.arctan2(2.0 * jxy, jxx - jyy), np.pi)
    theta[theta >= np.pi] = 0.0            # mod of -0.0 / -tiny rounds up to pi
    return c, tensor, ratio, theta, lmax


def polygon_shape(vertices) -> dict:
    """Area, centroid, aspect ratio b/a, long-axis orientation and equivalent-ellipse semi-axes
    of one simple polygon.

    vertices: (k, 2) in m, either orientation. Same formulas as the per-cell quantities of
    :func:`find_cells` (area second-moment tensor about the centroid). The semi-axes are those of
    the uniform ellipse with the same area A and tensor: its second moment is A a^2 / 4 along the
    major axis and A b^2 / 4 along the minor one, so a = 2 sqrt(lambda_max / A) and b = a b/a.
    Returns {"area" m^2 (negative for a clockwise polygon), "centroid" (2,) m, "aspect_ratio",
    "orientation" rad in [0, pi), "semi_axes" (2,) m = (a, b) with a >= b}.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3:
        raise ValueError(f"vertices: shape {v.shape}; expected (k, 2) with k >= 3")
    rel = v - v[0]
    d = np.roll(rel, -1, axis=0) - rel
    lab = np.zeros(v.shape[0], dtype=np.int64)
    area, first, second = _polygon_moments(lab, 1, rel, d)
    sign = np.sign(area)                   # the moments of a clockwise walk change sign
    off, _, ratio, theta, lmax = _shape(area * sign, first * sign, second * sign)
    a = 2.0 * np.sqrt(lmax[0] / (area[0] * sign[0]))
    return {"area": float(area[0]), "centroid": v[0] + off[0], "aspect_ratio": float(ratio[0]),
            "orientation": float(theta[0]), "semi_axes": np.array([a, a * ratio[0]])}


def cell_polygons(members, member_offsets, position, box) -> list[np.ndarray]:
    """Unwrapped polygons of cells: for cell k the positions (order[k], 2) m of its discs
    ``members[member_offsets[k]:member_offsets[k+1]]`` in loop order, the first one where it is
    in the box and each next one its minimum-image neighbour (:func:`taichi_dem.geometry.unwrap_loop`)."""
    members = np.asarray(members, dtype=np.int64)
    offs = np.asarray(member_offsets, dtype=np.int64)
    x = np.asarray(position, dtype=np.float64)
    return [unwrap_loop(x[members[offs[k]:offs[k + 1]]], box) for k in range(offs.size - 1)]


def mean_order_of_z(z):
    """Mean cell order c = 2 z / (z - 2) of a cellular contact graph on the torus with mean
    coordination z (paper eq. 2, from V - E + F = 0); nan where z <= 2. Shape of ``z``."""
    z = np.asarray(z, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(z > 2.0, 2.0 * z / (z - 2.0), np.nan)


def _point_in_faces(q: np.ndarray, face_of_he: np.ndarray, n_cells: int, root_pos: np.ndarray,
                    rel: np.ndarray, d: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Crossing-number test: bool (n_cells,) True for cells whose polygon contains point q (2,).

    q is brought to the minimum image relative to each cell's root disc, so a cell must extend
    less than half a box length from its root disc (true for every cell of a percolating network
    in a box wider than its largest void).
    """
    qr = minimum_image(q - root_pos[face_of_he], box)
    x0, y0 = rel[:, 0] - qr[:, 0], rel[:, 1] - qr[:, 1]
    x1, y1 = x0 + d[:, 0], y0 + d[:, 1]
    crosses = (y0 > 0) != (y1 > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = x0 + (0 - y0) * (x1 - x0) / (y1 - y0)
    hit = crosses & (xc > 0)
    return (np.bincount(face_of_he, hit.astype(np.int64), minlength=n_cells) % 2) == 1


def _empty_result(n: int, box: np.ndarray, radius, z_all: float, rattler_fraction: float,
                  nd: dict) -> CellResult:
    z = np.zeros(0)
    return CellResult(order=np.zeros(0, np.int64), area=z, centroid=np.zeros((0, 2)),
                      second_moment=np.zeros((0, 2, 2)), aspect_ratio=z.copy(), orientation=z.copy(),
                      encloses_floating=np.zeros(0, bool), members=np.zeros(0, np.int64),
                      member_offsets=np.zeros(1, np.int64), V=0, E=0, F=0, z=0.0, z_all=z_all,
                      rattler_fraction=rattler_fraction, c_mean=float("nan"), euler=0,
                      area_residual=-float(box[0] * box[1]), non_disc_faces=nd, box=box,
                      radius=radius, n_discs=n, main_component=np.zeros(n, bool))


# ----------------------------------------------------------------------------- public entry
def find_cells(position, box, pairs, radius=None) -> CellResult:
    """Granular cells of a doubly periodic disc packing.

    position: (N, 2) disc centres in m, inside [0, Lx] x [0, Ly].
    box: (Lx, Ly) in m.
    pairs: (M, 2) integer disc indices of touching discs, each contact once (any orientation).
    radius: disc radius R in m (optional; only used for ``area_over_vg`` and checks).

    Returns a :class:`CellResult`. With no contacts (or nothing left after pruning) the result has
    no cells: empty per-cell arrays, V = E = F = 0, c_mean = nan, area_residual = -Lx*Ly and
    ``non_disc_faces`` all zero. Non-disc faces are handled by the rule in the module docstring.
    Raises ValueError for malformed input (see :func:`validate_inputs`).
    """
    x, b, p, r = validate_inputs(position, box, pairs, radius)
    n = x.shape[0]
    z_all = 2.0 * p.shape[0] / n if n else 0.0
    nd = {"wrapping": 0, "outer": 0, "floating_faces": 0, "floating_components": 0,
          "floating_discs": 0, "enclosing": 0}
    keep = prune(p, n)
    pk = p[keep]
    alive = np.zeros(n, dtype=bool)
    alive[pk.ravel()] = True
    rattler_fraction = 1.0 - alive.sum() / n if n else 0.0
    if pk.shape[0] == 0:
        return _empty_result(n, b, r, z_all, float(rattler_fraction), nd)
    _check_branches(pk, x, b)

    comp = _components(pk, n)
    sizes = np.bincount(comp[alive], minlength=comp.max() + 1)
    main = int(np.argmax(sizes))          # argmax -> first max -> lowest disc id on ties
    in_main = alive & (comp == main)
    floating = alive & ~in_main
    nd["floating_components"] = int(np.count_nonzero(sizes[np.arange(sizes.size) != main]))
    nd["floating_discs"] = int(floating.sum())

    origin, target, d, nxt = _half_edges(pk, x, b)
    n_faces, label = _face_labels(nxt)
    root, rel, steps, winding = _unwrap_cycles(nxt, label, n_faces, d)
    area, first, second = _polygon_moments(label, n_faces, rel, d)

    face_main = in_main[origin[root]]
    nd["floating_faces"] = int(np.count_nonzero(~face_main))
    wraps = np.hypot(winding[:, 0], winding[:, 1]) > 0.5 * b.min()
    outer = ~wraps & (area <= 0)
    nd["wrapping"] = int(np.count_nonzero(wraps & face_main))
    nd["outer"] = int(np.count_nonzero(outer & face_main))
    is_cell = face_main & ~wraps & ~outer

    # renumber cells 0..F_c-1 in face-label order; -1 for excluded walks
    cell_id = np.full(n_faces, -1, dtype=np.int64)
    cell_id[is_cell] = np.arange(np.count_nonzero(is_cell))
    n_cells = int(is_cell.sum())
    he_cell = cell_id[label]
    sel = he_cell >= 0
    order = np.bincount(he_cell[sel], minlength=n_cells).astype(np.int64)
    c_area = area[is_cell]
    off, tensor, ratio, theta = _shape(c_area, first[is_cell], second[is_cell])[:4]
    root_pos = x[origin[root[is_cell]]]
    centroid = np.mod(root_pos + off, b)
    centroid[centroid >= b] = 0.0

    # members in loop order: sort selected half-edges by (cell, steps from root)
    hs = np.flatnonzero(sel)
    mo = hs[np.lexsort((steps[hs], he_cell[hs]))]
    members = origin[mo].astype(np.int64)
    member_offsets = np.concatenate([[0], np.cumsum(order)]).astype(np.int64)

    enclosing = np.zeros(n_cells, dtype=bool)
    if nd["floating_components"]:
        fl = np.flatnonzero(floating)
        reps = fl[np.unique(comp[fl], return_index=True)[1]]   # one disc per floating cluster
        for i in reps:                                           # loop over clusters, O(H) each
            enclosing |= _point_in_faces(x[i], he_cell[hs], n_cells, root_pos, rel[hs], d[hs], b)
    nd["enclosing"] = int(enclosing.sum())

    v_main = int(in_main.sum())
    e_main = int(np.count_nonzero(in_main[pk[:, 0]]))
    f_main = int(np.count_nonzero(face_main))
    return CellResult(order=order, area=c_area, centroid=centroid, second_moment=tensor,
                      aspect_ratio=ratio, orientation=theta, encloses_floating=enclosing,
                      members=members, member_offsets=member_offsets, V=v_main, E=e_main, F=f_main,
                      z=2.0 * e_main / v_main, z_all=z_all, rattler_fraction=float(rattler_fraction),
                      c_mean=float(order.mean()) if n_cells else float("nan"),
                      euler=v_main - e_main + f_main,
                      area_residual=float(c_area.sum() - b[0] * b[1]), non_disc_faces=nd, box=b,
                      radius=r, n_discs=n, main_component=in_main)


def _check_branches(pairs: np.ndarray, x: np.ndarray, box: np.ndarray) -> None:
    """The minimum image is ambiguous for branches of half a box length or more: reject them."""
    d = minimum_image(x[pairs[:, 1]] - x[pairs[:, 0]], box)
    frac = np.abs(d) / box
    if np.any(frac >= 0.499):
        k = int(np.flatnonzero((frac >= 0.499).any(axis=1))[0])
        raise ValueError(f"box: {box.tolist()} is too small for contact {pairs[k].tolist()} with branch "
                         f"{d[k].tolist()} m; every branch must be shorter than half the box")
