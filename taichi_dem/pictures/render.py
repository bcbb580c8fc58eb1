"""Offscreen force-chain frames (paper Fig. 3) and the live frame writer.

The renderer is a vectorised numpy rasteriser (no Taichi, no display, no matplotlib).  For
9000 discs / 18000 contacts at 1600x1600 on 2 CPU cores (``python -m taichi_dem.tools.bench_render``):
numpy ~90 ms/frame (+ ~60 ms PNG encode and atomic write), matplotlib Agg ~230 ms, PIL
ImageDraw ~56 ms but with integer line widths only and no periodic images (it would need
extra shifted draws).  numpy was kept: exact sub-pixel widths, periodic wrap for free, no
Taichi runtime needed (a Taichi kernel would require the caller's ``ti.init``).

Pixel mapping (:func:`world_to_pixel`)
--------------------------------------
The periodic box ``[0, Lx) x [0, Ly)`` maps onto the top ``H x W`` pixels of the image, with
``s = size / max(Lx, Ly)``, ``W = round(Lx s)``, ``H = round(Ly s)`` and the per-axis scales
``sx = W / Lx``, ``sy = H / Ly`` (so one box period is exactly W resp. H pixels)::

    col = x * sx            (continuous; pixel (row, col) has its centre at (row + .5, col + .5))
    row = (Ly - y) * sy     (y points up in the picture)

Everything is drawn with periodic wrap-around (pixel indices modulo W, H), so a disc or a force
line that crosses the box boundary shows up on both sides.  An optional legend strip of
:data:`LEGEND_HEIGHT` pixels is appended *below* the box area (``legend=True``), so the returned
image is ``(H + LEGEND_HEIGHT, W, 3)``; ``world_to_pixel`` is unaffected by it.

Force lines: one segment from ``x_i`` to ``x_i + branch_ij`` per contact (branch = minimum
image ``x_j - x_i``), drawn red for repulsive (``f_n > 0``) and blue for tensile forces, with
full width ``w = |f_n| / force_scale`` pixels (``force_scale`` in N per pixel; widths below
1 px are drawn 1 px wide so every contact stays visible).  By default ``force_scale`` is
chosen per frame so that the largest force gets ``max_width`` pixels; the legend strip states
it ("line width 1 px = X nN").
"""

from __future__ import annotations

import glob
import io
import os
import sys
import time
from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from taichi_dem.geometry import minimum_image
from taichi_dem.storage.durable import atomic_write, atomic_write_bytes
from taichi_dem.storage.snapshot import Snapshot

LEGEND_HEIGHT = 24

# palette indices of the label image
_BG, _DISC, _RIM, _COMP, _TENS = 0, 1, 2, 3, 4
_CELL0 = 16  # cell colours use palette entries 16..255
_N_CELL_COLOURS = 256 - _CELL0

BACKGROUND = (255, 255, 255)
DISC_FILL = (205, 205, 205)
DISC_RIM = (120, 120, 120)
FORCE_COMPRESSIVE = (220, 0, 0)
FORCE_TENSILE = (30, 80, 230)


# ----------------------------------------------------------------------------- geometry
def image_shape(box: Sequence[float], size: int = 1600) -> tuple[int, int]:
    """(H, W) of the box area of a frame of nominal ``size`` (longest side)."""
    lx, ly = float(box[0]), float(box[1])
    s = size / max(lx, ly)
    return max(1, int(round(ly * s))), max(1, int(round(lx * s)))


def world_to_pixel(xy: np.ndarray, box: Sequence[float], size: int = 1600) -> np.ndarray:
    """Continuous pixel coordinates ``(..., 2)`` as ``(col, row)`` of world points ``(..., 2)``.

    ``int(floor(col)), int(floor(row))`` is the pixel containing the point (before periodic
    wrap-around; positions inside the box give indices inside ``[0, W) x [0, H)``).
    """
    h, w = image_shape(box, size)
    xy = np.asarray(xy, dtype=np.float64)
    out = np.empty_like(xy)
    out[..., 0] = xy[..., 0] * (w / float(box[0]))
    out[..., 1] = (float(box[1]) - xy[..., 1]) * (h / float(box[1]))
    return out


def _scales(box, size):
    h, w = image_shape(box, size)
    return h, w, w / float(box[0]), h / float(box[1])


# ----------------------------------------------------------------------------- rasterisers
_Q = 4  # sub-pixel quantisation of disc centres (1/4 px) for the precomputed stamps
_STAMPS: dict = {}


def _disc_stamps(r: float, rim: float):
    """Pixel offsets (fill, rim) of a disc of radius r px for each of the _Q x _Q sub-pixel
    centre positions (centre at (floor + (q + .5) / _Q)); cached."""
    key = (round(float(r), 3), float(rim))
    if key not in _STAMPS:
        k = int(np.ceil(r)) + 1
        off = np.arange(-k, k + 1)
        oy, ox = np.meshgrid(off, off, indexing="ij")
        res = []
        for qy in range(_Q):
            for qx in range(_Q):
                d2 = (ox + 0.5 - (qx + 0.5) / _Q) ** 2 + (oy + 0.5 - (qy + 0.5) / _Q) ** 2
                ins = d2 <= r * r
                ri = max(r - rim, 0.0)
                rm = ins & (d2 > ri * ri) if rim > 0 else np.zeros_like(ins)
                fill = ins & ~rm
                res.append(((oy[fill], ox[fill]), (oy[rm], ox[rm])))
        if len(_STAMPS) > 64:
            _STAMPS.clear()
        _STAMPS[key] = (k, res)
    return _STAMPS[key]


def _stamp_discs(label, h, w, centres, r_px, rim_px):
    """Filled discs (label _DISC) with a rim of width rim_px (label _RIM), periodic.

    Discs of (nearly) equal radius share precomputed stamps; all fills are drawn before all
    rims so that every outline stays visible where neighbours overlap.
    """
    if len(centres) == 0:
        return
    r_px = np.broadcast_to(np.asarray(r_px, dtype=np.float64), (len(centres),))
    rq = np.round(r_px * 4) / 4
    flat = label.reshape(-1)
    groups = [(float(rv), np.flatnonzero(rq == rv)) for rv in np.unique(rq)]
    for layer, lab in ((0, _DISC), (1, _RIM)):
        for rv, members in groups:
            k, st = _disc_stamps(rv, rim_px)
            c = centres[members]
            bx = np.floor(c[:, 0]).astype(np.int64)
            by = np.floor(c[:, 1]).astype(np.int64)
            q = (np.minimum((c[:, 1] - by) * _Q, _Q - 1).astype(np.int64) * _Q
                 + np.minimum((c[:, 0] - bx) * _Q, _Q - 1).astype(np.int64))
            edge = (bx < k) | (by < k) | (bx >= w - k) | (by >= h - k)
            order = np.argsort(q, kind="stable")
            bounds = np.searchsorted(q[order], np.arange(_Q * _Q + 1))
            for g in range(_Q * _Q):
                sel = order[bounds[g]:bounds[g + 1]]
                oy, ox = st[g][layer]
                if len(sel) == 0 or len(oy) == 0:
                    continue
                e = edge[sel]
                si = sel[~e]
                flat[((by[si, None] + oy) * w + (bx[si, None] + ox)).ravel()] = lab
                se = sel[e]
                if len(se):
                    flat[(((by[se, None] + oy) % h) * w + (bx[se, None] + ox) % w).ravel()] = lab


def _stamp_segments(label, h, w, p0, p1, width, lab):
    """Thick segments p0->p1 (pixel coords, unwrapped) of full width ``width`` px, periodic.

    Each segment is walked along its major axis; for every major-axis pixel a short run of
    minor-axis pixels around the centre line is tested with the exact distance-to-segment
    criterion ``dist(pixel centre, segment) <= max(width, 1) / 2``.  ``lab`` is the palette
    index per segment.  Thin lines are drawn first so thick ones end up on top.
    """
    n = len(p0)
    if n == 0:
        return
    flat = label.reshape(-1)
    hw = (np.maximum(width, 1.0) * 0.5).astype(np.float32)
    lab = np.broadcast_to(np.asarray(lab, dtype=np.uint8), (n,))
    d = p1 - p0
    xmajor = np.abs(d[:, 0]) >= np.abs(d[:, 1])
    a = np.where(xmajor[:, None], p0, p0[:, ::-1]).astype(np.float64)   # (major, minor)
    b = np.where(xmajor[:, None], p1, p1[:, ::-1]).astype(np.float64)
    swap = b[:, 0] < a[:, 0]
    a, b = np.where(swap[:, None], b, a), np.where(swap[:, None], a, b)
    order = np.argsort(hw, kind="stable")
    chunk = 4096
    for s in range(0, n, chunk):
        sel = order[s:s + chunk]
        A, B, H, X = a[sel], b[sel], hw[sel], xmajor[sel]
        hmax = float(H.max())
        u0 = np.floor(A[:, 0] - H).astype(np.int64)
        nu = int(np.ceil((B[:, 0] - A[:, 0]).max() + 2 * hmax)) + 2
        nv = int(np.ceil(2 * hmax * 1.4143)) + 3          # |slope| <= 1 on the major axis
        U = u0[:, None] + np.arange(nu)[None, :]
        D = (B - A).astype(np.float32)
        dd = np.maximum((D * D).sum(1), np.float32(1e-12))
        den = np.where(np.abs(D[:, 0]) > 1e-9, D[:, 0], 1.0)
        slope = np.where(np.abs(D[:, 0]) > 1e-9, D[:, 1] / den, 0.0)
        uc = np.clip(U + 0.5, A[:, 0:1], B[:, 0:1])
        vc = A[:, 1:2] + (uc - A[:, 0:1]) * slope[:, None]
        V = ((np.floor(vc - 0.5).astype(np.int64) - (nv // 2) + 1)[:, :, None]
             + np.arange(nv)[None, None, :])
        Ub = np.broadcast_to(U[:, :, None], V.shape)
        pu = (Ub + 0.5 - A[:, 0, None, None]).astype(np.float32)
        pv = (V + 0.5 - A[:, 1, None, None]).astype(np.float32)
        t = (pu * D[:, 0, None, None] + pv * D[:, 1, None, None]) / dd[:, None, None]
        np.clip(t, 0, 1, out=t)
        ex = pu - t * D[:, 0, None, None]
        ey = pv - t * D[:, 1, None, None]
        inside = ex * ex + ey * ey <= (H * H)[:, None, None]
        col = np.where(X[:, None, None], Ub, V)[inside]
        row = np.where(X[:, None, None], V, Ub)[inside]
        if col.size == 0:
            continue
        if col.min() < 0 or row.min() < 0 or col.max() >= w or row.max() >= h:
            col %= w
            row %= h
        flat[row * w + col] = np.broadcast_to(lab[sel, None, None], inside.shape)[inside]


def _fill_polygons(label, h, w, polys_px, colour_index):
    """Even-odd fill of unwrapped pixel-coordinate polygons, periodic.  Grouped by order."""
    flat = label.reshape(-1)
    by_c: dict[int, list[int]] = {}
    for k, p in enumerate(polys_px):
        if len(p) >= 3:
            by_c.setdefault(len(p), []).append(k)
    for c, ks in by_c.items():
        P = np.stack([polys_px[k] for k in ks]).astype(np.float32)  # (n, c, 2)
        lo = np.floor(P.min(axis=1)).astype(np.int32)
        hi = np.ceil(P.max(axis=1)).astype(np.int32)
        ext = (hi - lo).max(axis=0) + 1
        # large windows only for the few large cells: split groups by window size
        sizes = (hi - lo).max(axis=1)
        for band in np.unique(np.ceil(np.log2(np.maximum(sizes, 1) + 1)).astype(int)):
            m = np.ceil(np.log2(np.maximum(sizes, 1) + 1)).astype(int) == band
            e = int(min(ext.max(), 2 ** band + 2))
            oy, ox = np.meshgrid(np.arange(e, dtype=np.int32), np.arange(e, dtype=np.int32),
                                 indexing="ij")
            oy = oy.ravel()
            ox = ox.ravel()
            Pm = P[m] - lo[m][:, None, :]
            cx = ox[None, :] + np.float32(0.5)
            cy = oy[None, :] + np.float32(0.5)
            inside = np.zeros((len(Pm), ox.size), dtype=bool)
            for i in range(c):
                x1, y1 = Pm[:, i, 0:1], Pm[:, i, 1:2]
                x2, y2 = Pm[:, (i + 1) % c, 0:1], Pm[:, (i + 1) % c, 1:2]
                cond = (y1 > cy) != (y2 > cy)
                with np.errstate(divide="ignore", invalid="ignore"):
                    xint = x1 + (cy - y1) * (x2 - x1) / (y2 - y1)
                inside ^= cond & (cx < xint)
            col = (lo[m][:, 0:1] + ox[None, :]) % w
            row = (lo[m][:, 1:2] + oy[None, :]) % h
            ci = np.asarray(colour_index)[np.asarray(ks)[m]]
            flat[(row * w + col)[inside]] = np.broadcast_to(ci[:, None], inside.shape)[inside]


def _format_si(x: float, unit: str) -> str:
    if not np.isfinite(x) or x == 0:
        return f"0 {unit}"
    for f, p in ((1e-15, "f"), (1e-12, "p"), (1e-9, "n"), (1e-6, "µ"), (1e-3, "m"), (1, ""),
                 (1e3, "k"), (1e6, "M")):
        if abs(x) < f * 1000:
            return f"{x / f:.3g} {p}{unit}"
    return f"{x:.3g} {unit}"


_FONT = None


def _legend_strip(text: str, width: int) -> np.ndarray:
    """A (LEGEND_HEIGHT, width, 3) white strip with ``text`` in matplotlib's DejaVu Sans, which
    has the Greek letters of the captions (mu)."""
    global _FONT
    if _FONT is None:
        import matplotlib
        _FONT = ImageFont.truetype(os.path.join(matplotlib.get_data_path(), "fonts", "ttf",
                                                "DejaVuSans.ttf"), 14)
    im = Image.fromarray(np.full((LEGEND_HEIGHT, width, 3), 255, dtype=np.uint8))
    ImageDraw.Draw(im).text((4, 4), text, fill=(0, 0, 0), font=_FONT)
    out = np.asarray(im).copy()
    out[0, :, :] = 0  # separator line
    return out


# ----------------------------------------------------------------------------- public API
def render_frame(position, radius, box, pairs, normal_force, branch=None, size: int = 1600,
                 cells=None, cell_values=None, cell_range=None, cell_cmap: str = "viridis",
                 force_scale: float | None = None, max_width: float | None = None,
                 legend: bool = True, caption: str = "", draw_discs: bool = True,
                 rim: bool = True) -> np.ndarray:
    """Rasterise one frame: discs (grey), force lines (red, width ∝ |f_n|), optional cells.

    Parameters
    ----------
    position : (N, 2) m, radius : float or (N,) m, box : (Lx, Ly) m
    pairs : (M, 2) int, normal_force : (M,) N (positive = repulsive)
    branch : (M, 2) m, minimum-image ``x_j - x_i``; computed from positions if None.
    cells : optional sequence of (k, 2) polygon vertex arrays in world coordinates, each
        *unwrapped* (consecutive vertices minimum-image neighbours); filled under the discs
        with colours from ``cell_values`` (e.g. the order c) through ``cell_cmap`` over
        ``cell_range`` (default: min..max of the values).
    force_scale : N per pixel of line width; default ``max|f_n| / max_width``.
    max_width : line width (px) of the largest force for the default scale (default 0.6 R).
    legend : append a LEGEND_HEIGHT-pixel strip stating the force scale (and ``caption``).

    Returns an ``(H [+ LEGEND_HEIGHT], W, 3)`` uint8 RGB image, see :func:`world_to_pixel`.
    """
    position = np.asarray(position, dtype=np.float64).reshape(-1, 2)
    box = np.asarray(box, dtype=np.float64).reshape(2)
    h, w, sx, sy = _scales(box, size)
    label = np.zeros((h, w), dtype=np.uint8)
    palette = np.zeros((256, 3), dtype=np.uint8)
    palette[_BG], palette[_DISC], palette[_RIM] = BACKGROUND, DISC_FILL, DISC_RIM
    palette[_COMP], palette[_TENS] = FORCE_COMPRESSIVE, FORCE_TENSILE

    rad = np.asarray(radius, dtype=np.float64)
    r_px = rad * 0.5 * (sx + sy)
    r_px_mean = float(np.mean(r_px)) if r_px.size else 1.0

    if cells is not None and len(cells):
        vals = np.asarray(cell_values if cell_values is not None else
                          [len(c) for c in cells], dtype=np.float64)
        lo_v, hi_v = cell_range if cell_range is not None else (np.nanmin(vals), np.nanmax(vals))
        q = np.clip((vals - lo_v) / max(hi_v - lo_v, 1e-300), 0, 1)
        cidx = (_CELL0 + np.round(q * (_N_CELL_COLOURS - 1))).astype(np.uint8)
        import matplotlib
        cmap = matplotlib.colormaps[cell_cmap]
        rgb = cmap(np.linspace(0, 1, _N_CELL_COLOURS))[:, :3]
        # lighten so that the discs and lines stay readable
        palette[_CELL0:] = np.round(255 * (0.45 * rgb + 0.55)).astype(np.uint8)
        polys = [world_to_pixel(np.asarray(c, dtype=np.float64), box, size) for c in cells]
        _fill_polygons(label, h, w, polys, cidx)

    if draw_discs and len(position):
        _stamp_discs(label, h, w, world_to_pixel(position, box, size), r_px,
                     1.0 if (rim and r_px_mean >= 3) else 0.0)

    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    fn = np.asarray(normal_force, dtype=np.float64).reshape(-1)
    if max_width is None:
        max_width = max(2.0, 0.6 * r_px_mean)
    fmax = float(np.abs(fn).max()) if fn.size else 0.0
    if force_scale is None:
        force_scale = fmax / max_width if fmax > 0 else 1.0
    if len(pairs):
        if branch is None:
            branch = minimum_image(position[pairs[:, 1]] - position[pairs[:, 0]], box)
        branch = np.asarray(branch, dtype=np.float64).reshape(-1, 2)
        p0 = world_to_pixel(position[pairs[:, 0]], box, size)
        p1 = p0 + branch * np.array([sx, -sy])
        width = np.abs(fn) / force_scale
        lab = np.where(fn >= 0, _COMP, _TENS).astype(np.uint8)
        _stamp_segments(label, h, w, p0, p1, width, lab)

    img = palette[label]
    if legend:
        text = f"line width 1 px = {_format_si(force_scale, 'N')}   max |f_n| = " \
               f"{_format_si(fmax, 'N')}   red: repulsive, blue: tensile"
        if caption:
            text = caption + "   " + text
        img = np.concatenate([img, _legend_strip(text, w)], axis=0)
    return img


def render_snapshot(snap: Snapshot, radius, size: int = 1600, **kw) -> np.ndarray:
    """:func:`render_frame` of a :class:`~taichi_dem.storage.snapshot.Snapshot`."""
    c = snap.contacts
    return render_frame(snap.state.position, radius, snap.state.box, c.pairs, c.normal_force,
                        c.branch, size=size, **kw)


def png_bytes(image: np.ndarray, compress_level: int = 1) -> bytes:
    """PNG encoding of an (H, W, 3) uint8 image (PIL, fast zlib level by default)."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(
        buf, format="PNG", compress_level=compress_level)
    return buf.getvalue()


def write_png(path: str | os.PathLike, image: np.ndarray, fsync: bool = False) -> str:
    """Write ``image`` as PNG atomically (:func:`taichi_dem.storage.durable.atomic_write_bytes`);
    returns the path as a string."""
    return os.fspath(atomic_write_bytes(path, png_bytes(image), fsync=fsync))


class FrameWriter:
    """Frames of a running simulation into ``OUT/frames/``.

    ``maybe_write(step, snap)`` writes ``frame_{step:09d}.png`` when ``step % every == 0`` (and
    replaces ``latest.png`` atomically); ``write(name, snap)`` writes ``name.png`` (and
    ``latest.png``) unconditionally, e.g. ``write("load_step_03", snap)``.  ``every <= 0``
    disables ``maybe_write``.  ``radius`` is the disc radius (m) used for every frame.
    """

    def __init__(self, out_dir, every: int = 1000, size: int = 1600, *, radius: float,
                 **render_kw):
        self.out_dir = os.fspath(out_dir)
        self.frames_dir = os.path.join(self.out_dir, "frames")
        os.makedirs(self.frames_dir, exist_ok=True)
        self.every = int(every)
        self.size = int(size)
        self.radius = radius
        self.render_kw = render_kw
        self.n_written = 0
        self.render_s = 0.0

    def _write(self, filename: str, snap, caption: str = "") -> str:
        t0 = time.perf_counter()
        img = render_snapshot(snap, self.radius, size=self.size, caption=caption, **self.render_kw)
        data = png_bytes(img)
        path = os.fspath(atomic_write_bytes(os.path.join(self.frames_dir, filename), data))
        atomic_write_bytes(os.path.join(self.frames_dir, "latest.png"), data)
        self.render_s += time.perf_counter() - t0
        self.n_written += 1
        return path

    def maybe_write(self, step: int, snap) -> str | None:
        if self.every <= 0 or step % self.every != 0:
            return None
        return self._write(f"frame_{int(step):09d}.png", snap, caption=f"step {int(step)}")

    def write(self, name: str, snap) -> str:
        name = name[:-4] if name.endswith(".png") else name
        return self._write(f"{name}.png", snap, caption=name)


def make_animation(out_dir, fps: float = 10.0, max_frames: int = 400,
                   gif_size: int = 640) -> dict[str, str | None]:
    """GIF (and MP4 if imageio's ffmpeg plugin is importable) from ``OUT/frames/frame_*.png``.

    Returns ``{"gif": path or None, "mp4": path or None}``; prints why a file was skipped.
    Frames are subsampled to at most ``max_frames`` and the GIF downscaled to ``gif_size``.
    """
    import imageio.v3 as iio
    frames_dir = os.path.join(os.fspath(out_dir), "frames")
    files = sorted(glob.glob(os.path.join(frames_dir, "frame_*.png")))
    result: dict[str, str | None] = {"gif": None, "mp4": None}
    if not files:
        print(f"make_animation: no frames in {frames_dir}", file=sys.stderr)
        return result
    if len(files) > max_frames:
        files = [files[i] for i in np.linspace(0, len(files) - 1, max_frames).astype(int)]
    imgs = [iio.imread(f)[..., :3] for f in files]
    h0, w0 = imgs[0].shape[:2]
    imgs = [im for im in imgs if im.shape[:2] == (h0, w0)]
    step = max(1, int(np.ceil(max(h0, w0) / gif_size)))
    small = [np.ascontiguousarray(im[::step, ::step]) for im in imgs]
    gif = os.path.join(os.fspath(out_dir), "animation.gif")
    atomic_write(gif, lambda tmp: iio.imwrite(tmp, np.stack(small), extension=".gif",
                                              duration=1000.0 / fps, loop=0), suffix=".gif")
    result["gif"] = gif
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        print("make_animation: imageio-ffmpeg not installed, MP4 skipped (GIF written)",
              file=sys.stderr)
        return result
    mp4 = os.path.join(os.fspath(out_dir), "animation.mp4")
    # even dimensions for yuv420p
    ev = [np.ascontiguousarray(im[: h0 - h0 % 2, : w0 - w0 % 2]) for im in imgs]
    try:
        atomic_write(mp4, lambda tmp: iio.imwrite(tmp, np.stack(ev), plugin="FFMPEG", fps=fps),
                     suffix=".mp4")
        result["mp4"] = mp4
    except Exception as exc:  # pragma: no cover - depends on the ffmpeg build
        print(f"make_animation: MP4 failed ({exc}); GIF written", file=sys.stderr)
    return result
