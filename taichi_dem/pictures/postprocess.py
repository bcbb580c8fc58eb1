"""Everything drawn after a run: cells file, the paper's figures, the animation, the report."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

from taichi_dem.analysis.run_cells import write_run_cells
from taichi_dem.pictures.figures import make_figures
from taichi_dem.pictures.render import make_animation
from taichi_dem.pictures.report import report_command


def post_process(out_dir, run_file: str = "run.h5", quiet: bool = False) -> None:
    """Cells (``RUN.cells.h5``), figures (``figures/``), animation (from ``frames/``) and
    ``report.html`` of a finished (or partial) run in ``out_dir``."""
    out = Path(out_dir)
    run = str(out / run_file)
    with contextlib.redirect_stdout(io.StringIO()) if quiet else contextlib.nullcontext():
        path, steps = write_run_cells(run, None)
        if not quiet:
            print(f"wrote {path} ({len(steps)} load steps)")
        make_figures([run], str(out / "figures"), log=(lambda *a: None) if quiet else print)
        if (out / "frames").is_dir():
            make_animation(out)
        report_command([run], out=str(out / "report.html"))
