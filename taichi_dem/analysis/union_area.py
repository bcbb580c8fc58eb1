"""Exact area of the union of N equal discs in a doubly periodic box, and the void ratio it gives.

The void ratio the run records, e = (A_box - N pi R^2) / (N pi R^2), counts every overlap lens
twice. This module counts each covered point once: e_union = (A_box - A_union) / A_union.

Method (Green's theorem, exact for any overlap pattern, triple and higher overlaps included).
The area of a region is (1/2) \\oint (x dy - y dx) along its boundary; the boundary of a union of
discs is made of the arcs of each circle not covered by any other disc, so in the plane

    A_union = sum_i (1/2) \\int_{free arcs of i} (x dy - y dx).

In a periodic box that global form fails for a cluster that wraps around the box (its boundary
curves are not closed in the plane). It is made local by cutting the union along the radical
axes: for equal radii the radical axis of an overlapping pair i, j is their perpendicular
bisector, which passes through both intersection points of the circles, so the union is
partitioned into the convex pieces P_i = D_i \\cap V_i (disc i clipped by the half-planes
H_ij = {p : |p - c_i| <= |p - c_j|} of its overlapping neighbours j; non-overlapping
neighbours do not cut D_i). A point of circle i lies outside H_ij exactly when it is inside
D_j, so the circular part of dP_i is exactly the free arcs of circle i; the rest of dP_i is
chord segments on the bisectors, each shared by the two pieces it separates and traversed in
opposite directions, so in a global frame their contributions cancel and the sum is the arc
integral above. Evaluated in a frame centred on c_i (minimum-image neighbours), with
free angle phi_i (rad) and the length L_ij of the part of chord ij that bounds P_i,

    |P_i| = (R^2 / 2) phi_i + (1/2) sum_j (d_ij / 2) L_ij,        A_union = sum_i |P_i|,

which holds on the torus for any configuration. Everything is vectorised over discs, arcs and
neighbour pairs (sum over discs of degree^2 chord clippings).

Discs at identical positions are counted once (the later index is covered by the earlier one).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from taichi_dem.analysis.cells import validate_inputs
from taichi_dem.geometry import minimum_image, wrap

__all__ = ["union_area", "void_ratio_union", "overlapping_pairs"]

TWO_PI = 2.0 * np.pi


def _check(position, box, radius, pairs):
    """Validated (position (N,2), box (2,), pairs (M,2) i < j or None, radius) or ValueError."""
    if radius is None:
        raise ValueError("radius: None; the disc radius R (m) is required")
    empty = np.zeros((0, 2), dtype=np.int64)
    x, b, p, r = validate_inputs(position, box, empty if pairs is None else pairs, radius)
    if np.any(b < 4.0 * r):
        raise ValueError(f"box: {b.tolist()} m; each length must be >= 4R = {4.0 * r} m so that a "
                         "disc overlaps at most one periodic image of another")
    return x, b, (None if pairs is None else p), r


def overlapping_pairs(position, box, radius: float) -> np.ndarray:
    """All pairs of discs whose minimum-image centre distance is <= 2R, (M, 2) int64 with i < j.

    position (N, 2) m inside the box, box (2,) m, radius R m (``scipy.spatial.cKDTree`` with
    ``boxsize``). Pairs at exactly 2R touch without overlapping and contribute nothing.
    """
    x, b, _, r = _check(position, box, radius, None)
    return _find_pairs(x, b, r)


def _find_pairs(x: np.ndarray, box: np.ndarray, radius: float) -> np.ndarray:
    tree = cKDTree(wrap(x, box), boxsize=box)  # validated x in [0, L] wraps into [0, L) exactly
    return np.sort(tree.query_pairs(2.0 * radius, output_type="ndarray").astype(np.int64), axis=1)


def _segments(owner: np.ndarray, n: int):
    """Sort order of half-edges by owner, the owner's block start (n,) and degree (n,)."""
    srt = np.argsort(owner, kind="stable")
    deg = np.bincount(owner, minlength=n)
    start = np.concatenate([[0], np.cumsum(deg)[:-1]])
    return srt, start, deg


def _free_angle(owner: np.ndarray, phi: np.ndarray, theta: np.ndarray, n: int) -> np.ndarray:
    """Angle (n,) rad of each circle not covered by the arcs [phi - theta, phi + theta] of its
    half-edges (theta < pi/2): a sweep over the sorted arc end points of every circle."""
    s = np.mod(phi - theta, TWO_PI)
    e = np.mod(phi + theta, TWO_PI)
    covers_zero = np.bincount(owner, (s > e).astype(np.float64), minlength=n)
    ang = np.concatenate([s, e])
    delta = np.concatenate([np.ones_like(s), -np.ones_like(e)])
    own = np.concatenate([owner, owner])
    srt = np.lexsort((ang, own))
    ang, delta, own = ang[srt], delta[srt], own[srt]
    csum = np.cumsum(delta)
    deg = np.bincount(own, minlength=n)
    first = np.concatenate([[0], np.cumsum(deg)[:-1]])
    before = np.where(first > 0, csum[first - 1], 0.0)                # cumsum of earlier circles
    count = covers_zero[own] + csum - before[own]                      # arcs covering (ang_k, ang_k+1)
    last = np.r_[own[1:] != own[:-1], True]
    nxt = np.where(last, ang[first[own]] + TWO_PI, np.r_[ang[1:], 0.0])
    gap = np.where(count < 0.5, nxt - ang, 0.0)
    free = np.full(n, TWO_PI)
    has = deg > 0
    free[has] = np.bincount(own, gap, minlength=n)[has]
    return free


def _chord_lengths(owner: np.ndarray, normal: np.ndarray, h: np.ndarray, radius: float,
                   n: int) -> np.ndarray:
    """Length (H,) of the part of each half-edge's chord (the line p . n = h in the owner's
    frame, inside its disc) that satisfies p . n_f <= h_f for every other half-edge f of the
    same owner."""
    srt, start, deg = _segments(owner, n)
    own_s, n_s, h_s = owner[srt], normal[srt], h[srt]
    w = np.sqrt(np.maximum(radius * radius - h_s * h_s, 0.0))
    cnt = deg[own_s]
    e_idx = np.repeat(np.arange(srt.size), cnt)
    f_idx = np.repeat(start[own_s], cnt) + (np.arange(e_idx.size) - np.repeat(np.cumsum(cnt) - cnt, cnt))
    ex, ey, fx, fy = n_s[e_idx, 0], n_s[e_idx, 1], n_s[f_idx, 0], n_s[f_idx, 1]
    a = ex * fy - ey * fx                           # chord e: p = h_e n_e + s t_e, t_e = (-ey, ex);
    c = h_s[f_idx] - h_s[e_idx] * (ex * fx + ey * fy)   # p . n_f <= h_f  <=>  s a <= c
    other = e_idx != f_idx
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = c / a
    hi = np.where(other & (a > 0), bound, np.inf)
    lo = np.where(other & (a < 0), bound, -np.inf)
    blocked = other & (a == 0) & (c < 0)                            # parallel chord cuts e off
    seg = np.concatenate([[0], np.cumsum(cnt)[:-1]])              # cnt >= 1: e pairs with itself
    hi_e = np.minimum(np.minimum.reduceat(hi, seg), w)
    lo_e = np.maximum(np.maximum.reduceat(lo, seg), -w)
    dead = np.bincount(e_idx, blocked, minlength=srt.size) > 0
    length_s = np.where(dead, 0.0, np.maximum(hi_e - lo_e, 0.0))
    length = np.empty_like(length_s)
    length[srt] = length_s
    return length


def _piece_areas(x: np.ndarray, box: np.ndarray, radius: float, pairs: np.ndarray) -> np.ndarray:
    """Area (N,) m^2 of each disc's piece D_i cap V_i of the union (module docstring)."""
    n = x.shape[0]
    d = minimum_image(x[pairs[:, 1]] - x[pairs[:, 0]], box)
    dist = np.hypot(d[:, 0], d[:, 1])
    covered = np.zeros(n, dtype=bool)
    covered[pairs[dist == 0.0, 1]] = True                           # identical discs count once
    keep = (dist < 2.0 * radius) & (dist > 0.0) & ~covered[pairs[:, 0]] & ~covered[pairs[:, 1]]
    p, d, dist = pairs[keep], d[keep], dist[keep]
    area = np.where(covered, 0.0, np.pi * radius * radius)
    if p.shape[0] == 0:
        return area
    owner = np.concatenate([p[:, 0], p[:, 1]])
    unit = np.concatenate([d, -d]) / np.concatenate([dist, dist])[:, None]
    h = 0.5 * np.concatenate([dist, dist])                          # centre to bisector, m
    phi = np.arctan2(unit[:, 1], unit[:, 0])
    theta = np.arccos(np.minimum(h / radius, 1.0))                  # half-angle of covered arc
    free = _free_angle(owner, phi, theta, n)
    chord = _chord_lengths(owner, unit, h, radius, n)
    piece = 0.5 * radius * radius * free + 0.5 * np.bincount(owner, h * chord, minlength=n)
    return np.where(covered, 0.0, piece)


def _union(x: np.ndarray, box: np.ndarray, radius: float, pairs: np.ndarray | None) -> float:
    """Union area of validated inputs; pairs None -> all overlapping pairs."""
    p = _find_pairs(x, box, radius) if pairs is None else pairs
    return float(_piece_areas(x, box, radius, p).sum())


def union_area(position, box, radius: float, pairs=None) -> float:
    """Exact area (m^2) of the union of N discs of radius R in the doubly periodic box.

    position: (N, 2) disc centres in m inside [0, Lx] x [0, Ly].
    box: (Lx, Ly) in m, each >= 4R.
    radius: R in m.
    pairs: (M, 2) integer disc indices that must include *every* overlapping pair (minimum-image
        centre distance < 2R), each once; listed pairs that do not overlap contribute nothing.
        ``None`` finds them with :func:`overlapping_pairs`. The run file's contact pairs (gap
        h <= 0) are such a list.

    Exact for any overlap pattern (module docstring); area <= N pi R^2 with equality when no
    two discs overlap. Raises ValueError naming the bad argument.
    """
    x, b, p, r = _check(position, box, radius, pairs)
    return _union(x, b, r, p)


def void_ratio_union(position, box, radius: float, pairs=None) -> float:
    """Void ratio with overlaps counted once, (A_box - A_union) / A_union (dimensionless).

    Arguments as :func:`union_area`; nan for N = 0.
    """
    x, b, p, r = _check(position, box, radius, pairs)
    if x.shape[0] == 0:
        return float("nan")
    a = _union(x, b, r, p)
    return float((b[0] * b[1] - a) / a)
