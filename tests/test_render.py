"""Force-chain frames: pixel placement, line width, periodic images, atomic writes."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

import conftest_figures as CF
from taichi_dem.pictures import render as R
from taichi_dem.state import Contacts, State
from taichi_dem.storage.reader import RunReader
from taichi_dem.storage.snapshot import Snapshot
from taichi_dem.tools.bench_render import bench_packing, bench_render

RED = np.array(R.FORCE_COMPRESSIVE)
DISC = np.array(R.DISC_FILL)
WHITE = np.array(R.BACKGROUND)


def px(img, xy, box, size):
    col, row = R.world_to_pixel(np.asarray(xy, float), box, size)
    return img[int(np.floor(row)), int(np.floor(col))]


def is_red(c):
    return np.array_equal(np.asarray(c), RED)


def test_world_to_pixel_mapping_and_shape():
    box = (20.0, 10.0)
    assert R.image_shape(box, 400) == (200, 400)
    p = R.world_to_pixel(np.array([[0.0, 10.0], [20.0, 0.0], [5.0, 2.5]]), box, 400)
    np.testing.assert_allclose(p, [[0, 0], [400, 200], [100, 150]])
    img = R.render_frame(np.zeros((0, 2)), 1.0, box, np.zeros((0, 2), int), np.zeros(0),
                         size=400, legend=False)
    assert img.shape == (200, 400, 3) and img.dtype == np.uint8
    with_legend = R.render_frame(np.zeros((0, 2)), 1.0, box, np.zeros((0, 2), int), np.zeros(0),
                                 size=400)
    assert with_legend.shape == (200 + R.LEGEND_HEIGHT, 400, 3)


def test_discs_and_force_line_where_they_must_be():
    box, size = (10.0, 10.0), 200          # 20 px per unit, R = 1 -> 20 px radius
    pos = np.array([[3.0, 5.0], [5.0, 5.0], [7.5, 8.0]])
    img = R.render_frame(pos, 1.0, box, [[0, 1]], [1.0], size=size, legend=False)
    assert is_red(px(img, (4.0, 5.0), box, size))            # contact point, on the line
    assert is_red(px(img, (3.0, 5.0), box, size))            # line starts at the centre
    assert np.array_equal(px(img, (3.0, 5.6), box, size), DISC)   # inside disc 0, off the line
    assert np.array_equal(px(img, (7.5, 8.0), box, size), DISC)   # lone disc, no line
    assert np.array_equal(px(img, (7.5, 5.0), box, size), WHITE)  # empty space
    assert np.array_equal(px(img, (4.0, 8.0), box, size), WHITE)
    # the rim is darker than the fill
    assert np.array_equal(px(img, (7.5, 8.0 + 0.98), box, size), np.array(R.DISC_RIM))
    # nothing red outside the segment (60..100 px, row 100) widened by the half width
    # (default: the largest force gets max_width = 0.6 R = 12 px, round caps)
    red = np.all(img == RED, axis=-1)
    rows, cols = np.nonzero(red)
    assert cols.min() >= 53 and cols.max() <= 107 and rows.min() >= 93 and rows.max() <= 107
    assert red[:, 80].sum() == 12


def test_larger_force_draws_a_thicker_line():
    box, size = (10.0, 10.0), 200
    pos = np.array([[2.0, 3.0], [4.0, 3.0], [2.0, 7.0], [4.0, 7.0]])
    img = R.render_frame(pos, 1.0, box, [[0, 1], [2, 3]], [2.0, 6.0], size=size,
                         force_scale=1.0, legend=False)
    red = np.all(img == RED, axis=-1)
    col = int(R.world_to_pixel(np.array([3.0, 0.0]), box, size)[0])
    thin = red[:, col][100:].sum()     # y = 3 -> lower half of the picture
    thick = red[:, col][:100].sum()
    assert thin == 2 and thick == 6
    assert 2.5 < thick / thin < 3.5


def test_default_scale_and_legend_text_strip():
    box = (10.0, 10.0)
    pos = np.array([[2.0, 3.0], [4.0, 3.0]])
    img = R.render_frame(pos, 1.0, box, [[0, 1]], [3e-9], size=200, max_width=6)
    strip = img[-R.LEGEND_HEIGHT + 2:]
    assert (strip.sum(axis=-1) < 200).sum() > 50     # some dark text was drawn
    red = np.all(img[:200] == RED, axis=-1)
    assert red[:, 60].sum() == 6                      # max force -> max_width px
    assert R._format_si(5e-10, "N") == "500 pN"
    assert R._format_si(2.5e-9, "N") == "2.5 nN"


def test_line_across_periodic_boundary_drawn_on_both_sides():
    box, size = (10.0, 10.0), 200
    pos = np.array([[0.5, 5.0], [9.5, 5.0]])      # touching across x = 0 / x = 10
    pairs = [[0, 1]]
    img = R.render_frame(pos, 1.0, box, pairs, [1.0], size=size, legend=False)
    # minimum-image branch computed internally; line goes from 0.5 to -0.5 == 9.5
    assert is_red(px(img, (0.1, 5.0), box, size))
    assert is_red(px(img, (9.9, 5.0), box, size))
    assert is_red(px(img, (0.0 + 1e-6, 5.0), box, size))
    # the wrong (non-periodic) line through the middle of the box must not appear
    assert np.array_equal(px(img, (5.0, 5.0), box, size), WHITE)
    # the discs themselves wrap: disc 0 reaches x = -0.5 -> pixels at x = 9.8 near y = 5.7
    assert not np.array_equal(px(img, (9.8, 5.7), box, size), WHITE)
    # explicit branch, across y and x (a corner)
    pos2 = np.array([[0.3, 0.3], [9.7, 9.7]])
    img2 = R.render_frame(pos2, 0.5, box, pairs, [1.0], branch=[[-0.6, -0.6]], size=size,
                          legend=False)
    assert is_red(px(img2, (0.05, 0.05), box, size))
    assert is_red(px(img2, (9.95, 9.95), box, size))
    assert np.array_equal(px(img2, (5.0, 5.0), box, size), WHITE)


def test_tensile_force_drawn_blue_and_cells_filled():
    box, size = (10.0, 10.0), 200
    pos = np.array([[2.0, 2.0], [4.0, 2.0], [3.0, 2.0 + np.sqrt(3)]])
    pairs = [[0, 1], [0, 2], [1, 2]]
    img = R.render_frame(pos, 1.0, box, pairs, [1.0, -1.0, 1.0], size=size, legend=False,
                         draw_discs=False, cells=[pos], cell_values=[3.0])
    assert np.array_equal(px(img, (2.5, 2.0 + np.sqrt(3) / 2), box, size),
                          np.array(R.FORCE_TENSILE))
    centroid = pos.mean(axis=0)
    c = px(img, centroid, box, size)
    assert not np.array_equal(c, WHITE) and not is_red(c)      # cell colour
    assert np.array_equal(px(img, (8.0, 8.0), box, size), WHITE)


def test_write_png_is_atomic(tmp_path, monkeypatch):
    calls = []
    real_replace = os.replace

    def spy(src, dst):
        calls.append((os.fspath(src), os.fspath(dst)))
        assert os.path.getsize(src) > 0
        real_replace(src, dst)

    monkeypatch.setattr(R.os, "replace", spy)
    img = np.zeros((20, 30, 3), np.uint8)
    img[5, 7] = (1, 2, 3)
    out = tmp_path / "a.png"
    R.write_png(out, img)
    assert len(calls) == 1
    src, dst = calls[0]
    assert dst == str(out) and os.path.dirname(src) == str(tmp_path) and src != dst
    np.testing.assert_array_equal(iio.imread(out), img)
    assert sorted(os.listdir(tmp_path)) == ["a.png"]          # no temp file left behind


def _snap(n=40, seed=0):
    pos, r, box, pr, fn, br = bench_packing(n=n, n_contacts=2 * n, seed=seed, radius=1.0)
    n = len(pos)
    state = State(pos, np.zeros((n, 2)), np.zeros(n), box, np.zeros(2))
    return Snapshot(state, Contacts(pr, fn, np.zeros(len(pr)), br)), r


def test_frame_writer_files_and_latest(tmp_path, monkeypatch):
    snap, r = _snap()
    replaced = []
    real_replace = os.replace
    monkeypatch.setattr(R.os, "replace", lambda s, d: (replaced.append(os.fspath(d)),
                                                         real_replace(s, d)))
    fw = R.FrameWriter(tmp_path, every=10, size=120, radius=r)
    written = [fw.maybe_write(s, snap) for s in range(0, 31)]
    assert sum(w is not None for w in written) == 4
    fw.write("load_step_02", snap)
    names = sorted(os.listdir(tmp_path / "frames"))
    assert names == ["frame_000000000.png", "frame_000000010.png", "frame_000000020.png",
                     "frame_000000030.png", "latest.png", "load_step_02.png"]
    assert all(os.path.dirname(d) == str(tmp_path / "frames") for d in replaced)
    assert replaced.count(str(tmp_path / "frames" / "latest.png")) == 5
    latest = iio.imread(tmp_path / "frames" / "latest.png")
    np.testing.assert_array_equal(latest, iio.imread(tmp_path / "frames" / "load_step_02.png"))
    assert fw.n_written == 5 and fw.render_s > 0


def test_latest_png_never_partial_under_concurrent_reads(tmp_path):
    fw = R.FrameWriter(tmp_path, every=1, size=300, radius=1.0)
    snaps = [_snap(n=200, seed=s)[0] for s in range(3)]
    fw.write("first", snaps[0])
    latest = tmp_path / "frames" / "latest.png"
    stop = threading.Event()
    done = threading.Condition()
    errors, reads = [], [0]

    def reader():
        while not stop.is_set():
            try:
                with open(latest, "rb") as fh:
                    data = fh.read()
                im = iio.imread(data, extension=".png")
                assert im.ndim == 3 and im.shape[0] > 300 // 2
            except Exception as exc:  # a truncated PNG raises here
                errors.append(repr(exc))
            with done:
                reads[0] += 1
                done.notify_all()

    th = threading.Thread(target=reader)
    th.start()
    try:
        for k in range(40):
            with done:
                want = reads[0] + 1
            fw.maybe_write(k, snaps[k % 3])
            with done:  # at least one read ended after this write began (hang guard only)
                assert done.wait_for(lambda: reads[0] >= want, timeout=120)
    finally:
        stop.set()
        th.join()
    assert not errors, errors[:3]
    assert reads[0] >= 40


def test_make_animation_gif(tmp_path, capsys):
    snap, r = _snap()
    fw = R.FrameWriter(tmp_path, every=1, size=100, radius=r)
    for s in range(3):
        fw.maybe_write(s, snap)
    res = R.make_animation(tmp_path, gif_size=50)
    frames = iio.imread(res["gif"], index=None)
    assert frames.shape[0] == 3 and frames.shape[1] <= 100
    try:
        import imageio_ffmpeg  # noqa: F401
        assert res["mp4"] and os.path.getsize(res["mp4"]) > 0
    except ImportError:
        assert res["mp4"] is None and "MP4 skipped" in capsys.readouterr().err
    assert R.make_animation(tmp_path / "nothing") == {"gif": None, "mp4": None}


def test_render_frames_script_draws_every_snapshot(tmp_path):
    """viz/render_frames.py: one frame per snapshot and per load step, each the frame of that
    snapshot, and the animation of the periodic frames."""
    run_path = CF.make_run_file(tmp_path / "run.h5", n_steps=3, n=80, with_cells=False)
    script = Path(__file__).resolve().parents[1] / "viz" / "render_frames.py"
    out = tmp_path / "viz"
    res = subprocess.run([sys.executable, str(script), run_path, "--out", str(out), "--size",
                          "120"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    frames = out / "frames"
    with RunReader(run_path) as run:
        names = [f"frame_{run.snapshot(k).step:09d}.png" for k in range(run.n_snapshots)]
        names += [f"load_step_{i:02d}.png" for i in range(run.n_load_steps)]
        assert sorted(os.listdir(frames)) == sorted(names + ["latest.png"])
        for k in range(run.n_snapshots):
            snap = run.snapshot(k)
            want = R.render_snapshot(snap, run.radius, size=120, caption=f"step {snap.step}")
            np.testing.assert_array_equal(iio.imread(frames / names[k]), want)
        for i in range(run.n_load_steps):
            want = R.render_snapshot(run.load_step_snapshot(i), run.radius, size=120,
                                     caption=f"load_step_{i:02d}")
            np.testing.assert_array_equal(iio.imread(frames / f"load_step_{i:02d}.png"), want)
        n = run.n_snapshots
    assert iio.imread(out / "animation.gif", index=None).shape[0] == n


def test_bench_render_small():
    res = bench_render(n=400, n_contacts=800, size=300, repeats=1)
    assert res[0]["renderer"] == "numpy" and res[0]["ms_per_frame"] > 0
    assert abs(res[0]["n"] - 400) <= 10 and res[0]["contacts"] == 800


@pytest.mark.parametrize("n", [0, 1])
def test_degenerate_inputs(n):
    pos = np.full((n, 2), 0.5)
    img = R.render_frame(pos, 0.1, (1.0, 1.0), np.zeros((0, 2), int), np.zeros(0), size=50)
    assert img.shape == (50 + R.LEGEND_HEIGHT, 50, 3)
