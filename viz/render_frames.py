#!/usr/bin/env python
"""Force-chain frames of every load step of a run file (paper Fig. 3), and an animation.

usage: viz/render_frames.py RUN.h5 --out DIR [--size 1600]
"""
import argparse
import sys

from taichi_dem.pictures.render import FrameWriter, make_animation
from taichi_dem.storage.reader import RunReader


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_file")
    ap.add_argument("--out", required=True)
    ap.add_argument("--size", type=int, default=1600)
    a = ap.parse_args(argv)
    with RunReader(a.run_file) as run:
        fw = FrameWriter(a.out, every=1, size=a.size, radius=run.radius)
        for k in range(run.n_snapshots):
            snap = run.snapshot(k)
            fw.maybe_write(snap.step, snap)
        for i in range(len(run.load_steps().get("index", []))):
            fw.write(f"load_step_{i:02d}", run.load_step_snapshot(i))
    print(make_animation(a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
