"""Benchmark of :func:`taichi_dem.analysis.cells.find_cells` against a networkx face traversal.

``python -m taichi_dem.tools.bench_cells [--json] [--sizes 9000 144000] [--nx-max 144000]``

For each seeded jammed-like packing (:func:`taichi_dem.analysis.packings.jammed_packing`) it times

* ``find_cells`` (pruning, rotation system, face tracing, areas, shapes, members), best of
  ``repeat`` runs, with the peak of Python-tracked allocations (tracemalloc) of one run;
* the networkx reference on the *same pruned graph and the same rotation system* (networkx
  cannot embed on a torus): an ``nx.PlanarEmbedding`` is built from the angle-sorted neighbour
  order with ``add_half_edge`` (ccw reference), then every face is traced with
  ``traverse_face``. Only face tracing is timed there (no areas or shapes), so the speed-up is a
  lower bound. The face counts of both routes are compared (``faces`` vs ``networkx_faces``);
* networkx ``check_planarity`` (LR algorithm, its own embedding) + ``traverse_face`` on the
  non-periodic patch of the same packing (boundary-crossing contacts dropped), the route one
  would take without a rotation system (``nx_planarity_patch_s``; the torus graph itself is not
  planar).
"""

from __future__ import annotations

import argparse
import json as _json
import time
import tracemalloc

import numpy as np

from taichi_dem.analysis.cells import find_cells, prune
from taichi_dem.analysis.packings import jammed_packing
from taichi_dem.geometry import minimum_image

__all__ = ["bench_cells", "networkx_faces", "format_row"]


def networkx_faces(position: np.ndarray, box: np.ndarray, pairs: np.ndarray) -> int:
    """Number of faces of the rotation system of ``pairs`` traced by networkx (pruned graph)."""
    import networkx as nx   # bench extra, imported lazily

    pk = pairs[prune(pairs, len(position))]
    d = minimum_image(position[pk[:, 1]] - position[pk[:, 0]], box)   # both half-edges per edge:
    origin = np.concatenate([pk[:, 0], pk[:, 1]])                      # a->b and b->a (branch -d)
    target = np.concatenate([pk[:, 1], pk[:, 0]])
    d = np.concatenate([d, -d])
    ang = np.arctan2(d[:, 1], d[:, 0])
    srt = np.lexsort((ang, origin))
    g = nx.PlanarEmbedding()
    o, t = origin[srt].tolist(), target[srt].tolist()
    prev_o = None
    for u, v in zip(o, t):          # counter-clockwise around each disc
        if u != prev_o:
            g.add_half_edge(u, v)
            prev = v
            prev_o = u
        else:
            g.add_half_edge(u, v, ccw=prev)
            prev = v
    return _count_faces(g)


def _count_faces(embedding) -> int:
    """Number of faces of a networkx PlanarEmbedding, each traced once with traverse_face."""
    seen: set = set()
    n_faces = 0
    for u, v in embedding.edges():
        if (u, v) not in seen:
            embedding.traverse_face(u, v, mark_half_edges=seen)
            n_faces += 1
    return n_faces


def planarity_patch(position: np.ndarray, box: np.ndarray, pairs: np.ndarray) -> tuple[float, int]:
    """networkx ``check_planarity`` + face traversal of its embedding on the non-periodic patch
    (contacts crossing the periodic boundary dropped, then pruned). Returns (seconds, faces)."""
    import networkx as nx

    d = position[pairs[:, 1]] - position[pairs[:, 0]]
    inner = pairs[np.all(np.abs(d) < 0.5 * box, axis=1)]
    inner = inner[prune(inner, len(position))]
    g = nx.Graph(inner.tolist())
    t0 = time.perf_counter()
    ok, emb = nx.check_planarity(g)
    n_faces = _count_faces(emb)
    return time.perf_counter() - t0, n_faces


def _time(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_cells(sizes=(9000, 144000), repeat: int = 3, nx_max: int = 144000,
                seed: int = 0) -> list[dict]:
    """Time find_cells and the networkx route; returns one dict per size."""
    rows = []
    for n in sizes:
        x, box, pairs, r = jammed_packing(n, seed=seed)
        res = find_cells(x, box, pairs, radius=r)                 # warm-up
        t_cells = _time(lambda: find_cells(x, box, pairs, radius=r), repeat)
        tracemalloc.start()
        find_cells(x, box, pairs, radius=r)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        row = {"what": "cells", "n_discs": int(len(x)), "n_contacts": int(len(pairs)),
               "n_cells": res.n_cells, "faces": res.F, "find_cells_s": t_cells, "find_cells_peak_MiB": peak / 2**20,
               "networkx_s": None, "networkx_faces": None, "speedup": None}
        if n <= nx_max:
            try:
                t0 = time.perf_counter()
                row["networkx_faces"] = networkx_faces(x, box, pairs)
                row["networkx_s"] = time.perf_counter() - t0
                row["speedup"] = row["networkx_s"] / t_cells
                row["nx_planarity_patch_s"], row["nx_planarity_patch_faces"] = planarity_patch(x, box, pairs)
                row["speedup_vs_planarity"] = row["nx_planarity_patch_s"] / t_cells
            except ImportError:
                pass
        rows.append(row)
    return rows


def format_row(row: dict) -> str:
    """One human-readable line ``key=value, ...`` of a :func:`bench_cells` row."""
    return ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m taichi_dem.tools.bench_cells", description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--sizes", type=int, nargs="+", default=[9000, 144000])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--nx-max", type=int, default=144000, help="skip networkx above this size")
    a = ap.parse_args(argv)
    for row in bench_cells(sizes=a.sizes, repeat=a.repeat, nx_max=a.nx_max):
        print(_json.dumps(row) if a.json else format_row(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
