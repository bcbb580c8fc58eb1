"""Command line interface: ``taichi-dem run | bench | summary | cells | report | study | export``.

Each sub-command parses its arguments here and calls one function of the module that owns the
concept; heavy modules are imported lazily so ``taichi-dem --help`` is fast.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="taichi-dem", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run an oedometer program from a TOML config")
    r.add_argument("config", help="scene TOML file")
    r.add_argument("--out", required=True, help="output directory (run.h5, frames/, log)")
    r.add_argument("--resume", action="store_true", help="continue a killed run from its last snapshot")
    r.add_argument("--overwrite", action="store_true", help="replace an existing run in --out")
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.add_argument("--arch", default=None, help="override backend.arch (cpu, cuda, vulkan)")
    r.add_argument("--threads", type=int, default=None, help="override backend.threads")
    r.add_argument("--no-render", action="store_true", help="skip frames and figures")

    b = sub.add_parser("bench", help="engine benchmark on a dense cohesive packing")
    b.add_argument("--n", type=int, default=9000, help="number of discs")
    b.add_argument("--threads", type=int, nargs="*", default=None, help="thread counts (default 1 2)")
    b.add_argument("--steps", type=int, default=2000, help="timed steps per measurement")
    b.add_argument("--relax", type=int, default=20000, help="untimed relaxation steps of the scene")
    b.add_argument("--json", action="store_true", help="one JSON object per measurement")
    b.add_argument("--arch", default="cpu")
    b.add_argument("--kernel", choices=["auto", "serial", "parallel", "both"], default="auto",
                   help="step kernel (backend.kernel); both = serial and parallel rows")
    b.add_argument("--what", choices=["engine", "cells", "render", "lammps", "all"], default="engine",
                   help="lammps: the same scene in LAMMPS (lmp on the PATH), --threads = MPI ranks")

    s = sub.add_parser("summary", help="per-load-step table of a run file")
    s.add_argument("run_file")
    s.add_argument("--json", action="store_true", help="one JSON object per load step")

    c = sub.add_parser("cells", help="granular-cell analysis of every load step of a run file")
    c.add_argument("run_file")
    c.add_argument("--json", action="store_true", help="one JSON object per load step")
    c.add_argument("--out", default=None, help="companion file (default RUN.cells.h5)")

    rep = sub.add_parser("report", help="self-contained HTML report with the paper's figures")
    rep.add_argument("run_files", nargs="+")
    rep.add_argument("--out", required=True, help="REPORT.html")

    e = sub.add_parser("export", help="write snapshots for OVITO (gsd, xyz), ParaView (vtu) or LAMMPS")
    e.add_argument("run_file")
    e.add_argument("--format", required=True, help="gsd | xyz | vtu | lammps")
    e.add_argument("--out", required=True, help="output file: NAME.gsd, NAME.xyz, NAME.pvd (+ folder "
                   "NAME/), or a LAMMPS data file (a * in it is replaced by each snapshot's step)")
    e.add_argument("--frames", default="load-steps",
                   help="load-steps (default) | all | comma-separated snapshot indices (-1 = last)")
    e.add_argument("--units", default="nm", help="si | nm (default: nm, ns, ag, pN) | radius (R, m, F0)")

    st = sub.add_parser("study", help="speed-versus-error study of the numerical knobs")
    st.add_argument("--out", required=True, help="output directory for the table and plots")
    st.add_argument("--n", type=int, default=900)
    st.add_argument("--quick", action="store_true", help="fewer settings (for tests)")
    return p


def _run(args) -> int:
    """``taichi-dem run CONFIG --out DIR [--resume | --overwrite] [--quiet] [--no-render]``."""
    from taichi_dem import config as config_mod
    from taichi_dem.engine.simulation import SimulationError
    from taichi_dem.protocol.oedometer import RUN_FILE, Oedometer

    if args.resume and args.overwrite:
        raise ValueError("--resume and --overwrite exclude each other")
    mode = "resume" if args.resume else "overwrite" if args.overwrite else "new"
    path = Path(args.config)
    cfg = config_mod.load(path)  # validated even with --resume (the run file's own is used)
    text = None
    if mode != "resume":
        text = path.read_text()
        overrides = {k: v for k, v in (("arch", args.arch), ("threads", args.threads))
                     if v is not None}  # validated by the config (--threads 0 is an error)
        if overrides:
            cfg = cfg.replace(backend=overrides)
    job = Oedometer(cfg, args.out, mode=mode, quiet=args.quiet, render=not args.no_render,
                    config_toml=text)
    try:
        rows = job.run()
    except SimulationError as exc:
        print(f"taichi-dem run: {exc}", file=sys.stderr)
        return 3
    if job.render:
        from taichi_dem.pictures.postprocess import post_process
        post_process(args.out, RUN_FILE, quiet=args.quiet)
    if not args.quiet:
        bad = [r["index"] for r in rows if not r["equilibrated"]]
        print(f"done: {len(rows)} load steps in {args.out}/{RUN_FILE}"
              + (f"; NOT equilibrated: load steps {bad}" if bad else ""), file=sys.stderr)
    return 0


def _summary(path: str, as_json: bool) -> int:
    """``taichi-dem summary RUN.h5 [--json]``: the load-step table (works on a live run)."""
    from taichi_dem.protocol.table import summary_json, summary_text
    from taichi_dem.storage.reader import RunReader

    with RunReader(path) as run:
        table = run.load_steps()
        head = f"{path}: {run.n_particles} discs, {run.n_snapshots} snapshots, {run.n_load_steps} load steps"
    if as_json:
        for line in summary_json(table):
            print(line)
    else:
        print(summary_text(table, head), end="")
    return 0


def cells_command(run_path: str, as_json: bool, out: str | None) -> int:
    """``taichi-dem cells RUN.h5 [--json] [--out F]``: analyse, write the companion file, report.

    Prints one JSON object per load step with ``--json`` (non-finite numbers as null), else a
    short table. Returns the exit status 0.
    """
    from taichi_dem.analysis.run_cells import write_run_cells   # scipy, h5py: lazy

    path, steps = write_run_cells(run_path, out)
    if as_json:
        for st in steps:
            print(json.dumps({k: None if isinstance(v, float) and not math.isfinite(v) else v
                              for k, v in st.scalars().items()}))
    else:
        cols = ("load_step", "p_ext", "n_cells", "z", "c_mean", "euler", "area_residual_rel",
                "non_disc_faces", "aspect_ratio_mean", "fit_alpha", "fit_preferred")
        print(" ".join(f"{c:>14}" for c in cols))
        for st in steps:
            s = st.scalars()
            print(" ".join(f"{s[c]:>14}" if isinstance(s[c], str) else f"{s[c]:>14.6g}" for c in cols))
        print(f"wrote {path} ({len(steps)} load steps)")
    return 0


def _export(args) -> int:
    """``taichi-dem export RUN.h5 --format F --out PATH [--frames ...] [--units ...]``."""
    from taichi_dem.export import export_run

    res = export_run(args.run_file, args.format, args.out, frames=args.frames, units=args.units)
    for note in res.notes:
        print(f"note: {note}", file=sys.stderr)
    print(f"wrote {len(res.snapshots)} snapshot(s) of {args.run_file} in {res.units.describe()}:")
    for path in res.files:
        print(f"  {path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "run":
            return _run(args)
        if args.command == "bench":
            from taichi_dem.tools.bench import bench_command
            return bench_command(args)
        if args.command == "summary":
            return _summary(args.run_file, args.json)
        if args.command == "cells":
            return cells_command(args.run_file, as_json=args.json, out=args.out)
        if args.command == "report":
            from taichi_dem.pictures.report import report_command
            return report_command(args.run_files, out=args.out)
        if args.command == "export":
            return _export(args)
        if args.command == "study":
            from taichi_dem.tools.study import study_command
            return study_command(args)
    except (ValueError, FileNotFoundError, FileExistsError, PermissionError) as exc:
        print(f"taichi-dem {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 1


if __name__ == "__main__":
    sys.exit(main())
