"""Benchmark of the force-chain renderer (:mod:`taichi_dem.pictures.render`) and two candidates.

``python -m taichi_dem.tools.bench_render [--json]`` (also ``taichi-dem bench --what render``)
times one frame of a seeded dense packing: the numpy rasteriser that the package uses, the PNG
encode + atomic write of its frame, and for comparison matplotlib Agg (EllipseCollection +
LineCollection) and PIL ImageDraw (one call per disc and line, integer widths, no periodic
images). The numbers that chose the numpy renderer are in the docstring of ``render``.
"""

from __future__ import annotations

import argparse
import json as _json
import os
import tempfile
import time
from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw

from taichi_dem.analysis.packings import jammed_packing
from taichi_dem.geometry import minimum_image
from taichi_dem.pictures.render import (BACKGROUND, DISC_FILL, DISC_RIM, FORCE_COMPRESSIVE,
                                        image_shape, render_frame, world_to_pixel, write_png)

__all__ = ["bench_packing", "bench_render", "format_row"]


def bench_packing(n: int = 9000, n_contacts: int = 18000, seed: int = 0, radius: float = 1e-6):
    """Seeded dense packing for benchmarks: :func:`taichi_dem.analysis.packings.jammed_packing`
    (about n discs), its contacts randomly subsampled to at most ``n_contacts``, log-normal
    forces (5 % tensile). Returns ``(position (N,2) m, radius m, box (2,) m, pairs (M,2),
    normal_force (M,) N, branch (M,2) m)``.
    """
    rng = np.random.default_rng(seed)
    # 3 % vacancies: ask for n / 0.97 sites to get about n discs
    pos, box, pr, _ = jammed_packing(int(round(n / 0.97)), seed=seed, radius=radius)
    if len(pr) > n_contacts:
        pr = pr[np.sort(rng.choice(len(pr), n_contacts, replace=False))]
    br = minimum_image(pos[pr[:, 1]] - pos[pr[:, 0]], box)
    fn = rng.lognormal(mean=np.log(1e-8), sigma=0.8, size=len(pr))
    fn[rng.random(len(pr)) < 0.05] *= -0.2
    return pos, radius, box, pr, fn, br


def _x_scale(box, size) -> float:
    """Pixels per m along x of a frame of nominal ``size`` (see ``render.world_to_pixel``)."""
    return image_shape(box, size)[1] / float(box[0])


def _render_mpl(position, radius, box, pairs, fn, branch, size=1600):
    """Candidate: matplotlib Agg (EllipseCollection + LineCollection)."""
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import EllipseCollection, LineCollection
    from matplotlib.figure import Figure
    h, w = image_shape(box, size)
    fig = Figure(figsize=(w / 100, h / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, box[0])
    ax.set_ylim(0, box[1])
    ax.axis("off")
    d = 2 * radius
    ax.add_collection(EllipseCollection(d, d, 0, units="xy", offsets=position,
                                        offset_transform=ax.transData,
                                        facecolors=[(0.8, 0.8, 0.8)], edgecolors="0.45",
                                        linewidths=0.5))
    p0 = position[pairs[:, 0]]
    segs = np.stack([p0, p0 + branch], axis=1)
    lw = np.abs(fn) / np.abs(fn).max() * 0.6 * radius * _x_scale(box, size) * 0.72  # px -> pt
    ax.add_collection(LineCollection(segs, linewidths=np.maximum(lw, 0.7), colors="red"))
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _render_pil(position, radius, box, pairs, fn, branch, size=1600):
    """Candidate: PIL ImageDraw, one call per disc / line (no periodic images)."""
    h, w = image_shape(box, size)
    sx, sy = w / float(box[0]), h / float(box[1])
    im = Image.new("RGB", (w, h), BACKGROUND)
    dr = ImageDraw.Draw(im)
    c = world_to_pixel(position, box, size)
    r = radius * sx
    for x, y in c.tolist():
        dr.ellipse((x - r, y - r, x + r, y + r), fill=DISC_FILL, outline=DISC_RIM)
    p0 = c[pairs[:, 0]]
    p1 = p0 + branch * np.array([sx, -sy])
    lw = np.maximum(1, np.round(np.abs(fn) / np.abs(fn).max() * 0.6 * r)).astype(int)
    for (x0, y0), (x1, y1), wd in zip(p0.tolist(), p1.tolist(), lw.tolist()):
        dr.line((x0, y0, x1, y1), fill=FORCE_COMPRESSIVE, width=wd)
    return np.asarray(im)


def bench_render(n: int = 9000, n_contacts: int = 18000, size: int = 1600, repeats: int = 3,
                 candidates: Sequence[str] = ("numpy",)) -> list[dict]:
    """Time one ``n``-disc frame at ``size`` px (mean of ``repeats`` after one warm-up).

    ``candidates`` from ``numpy`` (the renderer used), ``matplotlib``, ``pil``; ``png`` times the
    PNG encode + atomic write of the numpy frame. Returns one dict per candidate.
    """
    pos, r, box, pr, fn, br = bench_packing(n, n_contacts)
    funcs = {
        "numpy": lambda: render_frame(pos, r, box, pr, fn, br, size=size),
        "matplotlib": lambda: _render_mpl(pos, r, box, pr, fn, br, size=size),
        "pil": lambda: _render_pil(pos, r, box, pr, fn, br, size=size),
    }
    results = []
    with tempfile.TemporaryDirectory(prefix="bench_render_") as tmp:
        for name in candidates:
            if name == "png":
                img = funcs["numpy"]()
                f = lambda: write_png(os.path.join(tmp, "latest.png"), img)  # noqa: E731
            else:
                f = funcs[name]
            f()
            t0 = time.perf_counter()
            for _ in range(repeats):
                f()
            dt = (time.perf_counter() - t0) / repeats
            results.append({"what": "render", "renderer": name, "n": int(len(pos)),
                            "contacts": int(len(pr)), "size": int(size),
                            "ms_per_frame": round(dt * 1e3, 1), "repeats": int(repeats)})
    return results


def format_row(rec: dict) -> str:
    """One human-readable line of a :func:`bench_render` record."""
    return (f"render {rec['renderer']:10s} n={rec['n']} contacts={rec['contacts']} "
            f"{rec['size']}x{rec['size']}: {rec['ms_per_frame']:.1f} ms/frame")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m taichi_dem.tools.bench_render",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="one JSON object per candidate")
    ap.add_argument("--candidates", nargs="+", default=["numpy", "png", "matplotlib", "pil"],
                    choices=["numpy", "png", "matplotlib", "pil"])
    a = ap.parse_args(argv)
    for rec in bench_render(candidates=a.candidates):
        print(_json.dumps(rec) if a.json else format_row(rec))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
