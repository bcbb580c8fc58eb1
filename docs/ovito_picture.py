"""Render one frame of an exported GSD file with OVITO's Python module (offscreen, Tachyon):
the OVITO picture of the README ("Open in OVITO / ParaView / LAMMPS").

Needs only ``pip install ovito`` (not taichi-dem); on a headless Linux machine OVITO also needs
the Vulkan loader and a software driver (Debian: ``apt-get install libvulkan1
mesa-vulkan-drivers``), even for the Tachyon renderer. Usage::

    taichi-dem export out/quick/run.h5 --format gsd --out out/quick/run.gsd
    python docs/ovito_picture.py out/quick/run.gsd --frame -1 --out docs/img/ovito_quick.png

Discs are drawn light grey and partly transparent at their radius, the contacts (GSD bonds)
as lines whose width is proportional to |normal force| (the largest 0.6 R wide) and whose
colour is red for repulsive and blue for tensile forces, as in taichi-dem's own frames
(paper Fig. 3). The view is the periodic box, seen from +z.
"""

from __future__ import annotations

import argparse

import numpy as np
from ovito.io import import_file
from ovito.modifiers import PythonScriptModifier
from ovito.vis import BondsVis, ParticlesVis, TachyonRenderer, Viewport

MAX_WIDTH = 0.6  # bond width of the largest |normal force|, in disc radii
MIN_WIDTH = 0.06  # in disc radii, so that every contact stays visible
REPULSIVE, TENSILE = (220 / 255, 0.0, 0.0), (30 / 255, 80 / 255, 230 / 255)  # pictures/render.py


def style(frame: int, data) -> None:
    """Bond width from |normal_force| and colour from its sign; discs light grey."""
    fn = np.asarray(data.particles.bonds["normal_force"])
    radius = float(np.asarray(data.particles["Radius"])[0])
    scale = MAX_WIDTH * radius / max(float(np.abs(fn).max()), 1e-300)
    bonds = data.particles_.bonds_
    bonds.create_property("Width", data=np.maximum(np.abs(fn) * scale, MIN_WIDTH * radius))
    bonds.create_property("Color", data=np.where(fn[:, None] > 0, REPULSIVE, TENSILE))
    data.particles_.create_property("Color", data=np.full((data.particles.count, 3), 0.80))
    data.particles_.create_property("Transparency", data=np.full(data.particles.count, 0.35))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("gsd", help="a GSD file written by taichi-dem export --format gsd")
    ap.add_argument("--frame", type=int, default=-1, help="frame of the file (-1 = last)")
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--size", type=int, default=800, help="image width and height (pixels)")
    args = ap.parse_args()

    pipeline = import_file(args.gsd)
    frame = args.frame % pipeline.source.num_frames
    pipeline.modifiers.append(PythonScriptModifier(function=style))
    data = pipeline.compute(frame)
    data.particles.vis.shape = ParticlesVis.Shape.Circle
    data.particles.bonds.vis.shading = BondsVis.Shading.Flat
    data.cell.vis.line_width = 0.3 * float(np.asarray(data.particles["Radius"])[0])
    pipeline.add_to_scene()
    lx, ly = data.cell[0, 0], data.cell[1, 1]
    origin = data.cell[:2, 3]
    vp = Viewport(type=Viewport.Type.Top, fov=0.5 * max(lx, ly),
                  camera_pos=(origin[0] + lx / 2, origin[1] + ly / 2, 1.0), camera_dir=(0, 0, -1))
    vp.render_image(size=(args.size, args.size), filename=args.out, frame=frame,
                    background=(1, 1, 1), renderer=TachyonRenderer(shadows=False))
    print(f"wrote {args.out} (frame {frame} of {args.gsd}, step {data.attributes['Timestep']})")


if __name__ == "__main__":
    main()
