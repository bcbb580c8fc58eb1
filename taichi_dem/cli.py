"""Command line interface: ``taichi-dem run | bench | summary | cells | report | study | export |
sweep | ensemble``.

Each sub-command parses its arguments here and calls one function of the module that owns the
concept; heavy modules are imported lazily so ``taichi-dem --help`` is fast. Exit codes:
:mod:`taichi_dem.exitcodes`.
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import sys
from pathlib import Path

from taichi_dem import exitcodes

# errors of a write that more room would let succeed: the run stops with WRITE_FAILED
_NO_ROOM = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


def _count(minimum: int):
    """argparse type: an integer >= ``minimum`` (a non-positive step count is refused)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is not allowed: must be >= {minimum}")
        return value
    parse.__name__ = f"integer >= {minimum}"
    return parse


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="taichi-dem", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run an oedometer program from a TOML config",
                       epilog="exit codes: 0 done, 2 refused before any compute (bad config or "
                       "output, a resume with a changed config), 3 stopped on a blow-up, 4 a write "
                       "failed (full disk): the run file keeps its complete snapshots, --resume "
                       "continues")
    r.add_argument("config", help="scene TOML file")
    r.add_argument("--out", required=True, help="output directory (run.h5, frames/, log)")
    r.add_argument("--resume", action="store_true",
                   help="continue a killed run from its last snapshot; CONFIG must be the run's own "
                   "but for [output], [backend] and a load program extended by more load steps")
    r.add_argument("--overwrite", action="store_true", help="replace an existing run in --out")
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.add_argument("--arch", default=None, help="override backend.arch (cpu, cuda, vulkan)")
    r.add_argument("--threads", type=_count(1), default=None, help="override backend.threads")
    r.add_argument("--no-render", action="store_true", help="skip frames and figures")

    b = sub.add_parser("bench", help="engine benchmark on a dense cohesive packing")
    b.add_argument("--n", type=_count(2), nargs="+", default=[9000], help="numbers of discs")
    b.add_argument("--threads", type=_count(1), nargs="*", default=None,
                   help="thread counts (default 1 2)")
    b.add_argument("--steps", type=_count(1), default=2000, help="timed steps per measurement")
    b.add_argument("--relax", type=_count(0), default=20000,
                   help="untimed relaxation steps of the scene")
    b.add_argument("--scene", choices=["dense", "loose"], default="dense",
                   help="engine and phases: the relaxed dense packing or the loose start of an "
                   "oedometer run (tools/scenes.py)")
    b.add_argument("--json", action="store_true", help="one JSON object per measurement")
    b.add_argument("--arch", choices=["cpu", "cuda", "vulkan", "gpu"], default="cpu",
                   help="Taichi backend (backend.arch); a GPU arch times the parallel kernel "
                   "(--kernel auto)")
    b.add_argument("--sums", choices=["auto", "serial", "blocks"], default="auto",
                   help="engine and profile: the parallel kernel's measurement sums and list "
                   "build (backend.sums; auto: blocks on a GPU, serial on the CPU)")
    b.add_argument("--precision", choices=["f64", "f32"], nargs="+", default=["f64"],
                   help="engine and profile: numerics.precision of the timed rows (the scene "
                   "is relaxed in f64 once)")
    b.add_argument("--kernel", choices=["auto", "serial", "parallel", "persistent", "all"],
                   default="auto", help="step kernel (backend.kernel); all = a row for each")
    b.add_argument("--balance", choices=["adaptive", "equal", "both"], default="adaptive",
                   help="phases: the persistent team's split (backend.balance); both = the two "
                   "taking turns in one process")
    b.add_argument("--scaling", action="store_true",
                   help="N = 2000 ... 144000 (steps and relaxation scaled with N) instead of --n")
    b.add_argument("--calibrate", nargs="?", const="", default=None, metavar="FILE",
                   help="fit the step cost model of the run-time estimate on both scenes and "
                   "write it to FILE (default $TAICHI_DEM_COST_FILE or "
                   "~/.cache/taichi-dem/step_cost.json)")
    b.add_argument("--what", choices=["engine", "cells", "render", "lammps", "estimate", "phases",
                                      "profile", "all"],
                   default="engine", help="lammps: the same scene in LAMMPS (lmp on the PATH), "
                   "--threads = MPI ranks; estimate: the run-time estimate against the first "
                   "load step run for --steps steps; phases: where the persistent kernel's step "
                   "goes, per thread and phase (CPU); profile: Taichi's kernel profiler, the "
                   "time of each task of the step kernels (any arch)")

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
    st.add_argument("--n", type=_count(2), default=900)
    st.add_argument("--quick", action="store_true", help="fewer settings (for tests)")
    st.add_argument("--workers", type=_count(1), default=2, help="local worker processes")
    st.add_argument("--knobs", nargs="+", metavar="KNOB", default=None,
                    help="study only these knobs (default: all; taichi_dem/tools/study.py KNOBS)")

    sw = sub.add_parser("sweep", help="many runs over a grid of config keys, on Dask (local or a "
                        "cluster)", epilog="exit codes: 0 every run done, 1 some run failed (see "
                        "DIR/manifest.json), 2 bad sweep file or arguments (nothing written)")
    sw.add_argument("sweep_file", help="sweep TOML: base, [grid], [set], [[where]], [cluster]")
    sw.add_argument("--out", required=True, help="sweep directory (runs/, sweep.csv, manifest.json)")
    where = sw.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None,
                       help="address of a running Dask scheduler (tcp://HOST:PORT, tls://...)")
    where.add_argument("--workers", type=_count(1), default=None,
                       help="local worker processes (default: cores / threads-per-run), or Slurm "
                       "jobs with a [cluster] table")
    sw.add_argument("--threads-per-run", type=_count(1), default=1, help="backend.threads of each run")
    sw.add_argument("--retries", type=_count(0), default=2,
                    help="times a run whose process or worker died is tried again (resumed)")
    sw.add_argument("--dry-run", action="store_true", help="print the runs and their estimate, run nothing")
    sw.add_argument("--only", nargs="+", default=None, metavar="RUN",
                    help="run (or finish) only these runs of the sweep; the others are left as they are")
    sw.add_argument("--quiet", action="store_true", help="no progress output")
    sw.add_argument("--json", action="store_true", help="one JSON object per run on stdout")
    sw.add_argument("--tls-ca-file", default=None, help="CA certificate (PEM) of the scheduler's TLS")
    sw.add_argument("--tls-cert", default=None, help="this client's certificate (PEM)")
    sw.add_argument("--tls-key", default=None, help="this client's private key (PEM)")

    en = sub.add_parser("ensemble", help="statistics over the seeds of a sweep: mean, std, 95 %% CI; "
                        "differences between groups")
    en.add_argument("sweep_dirs", nargs="+", metavar="DIR",
                    help="sweep directories (DIR of taichi-dem sweep --out DIR: its manifest.json "
                    "and sweep.csv are read; several are pooled)")
    en.add_argument("--by", nargs="+", default=None, metavar="KEY",
                    help="group by these dotted config keys only (default: every key that differs "
                    "between runs, but system.seed, [output] and [backend])")
    what = en.add_mutually_exclusive_group()
    what.add_argument("--json", action="store_true", help="one JSON object per group and load step")
    what.add_argument("--trends", action="store_true",
                      help="the paper's six trends tested on the ensemble, with verdicts (Markdown)")
    what.add_argument("--effects", action="store_true",
                      help="each one-key change (a case against the default, the friction) in "
                      "units of the seed scatter, per load step (tools/effects.py)")
    en.add_argument("--steps", action="store_true",
                    help="with --effects: also a table of d at every load step for each change")
    en.add_argument("--markdown", action="store_true", help="the tables as Markdown")
    en.add_argument("--out", default=None, help="REPORT.html with Figs. 2, 4, 5, 12 and error bars")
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
    cfg = config_mod.load(path)  # with --resume: checked against the run's own (protocol.resume)
    overrides = {k: v for k, v in (("arch", args.arch), ("threads", args.threads))
                 if v is not None}  # validated by the config (--threads 0 is an error)
    if overrides:
        cfg = cfg.replace(backend=overrides)
    job = Oedometer(cfg, args.out, mode=mode, quiet=args.quiet, render=not args.no_render,
                    config_toml=path.read_text())
    try:
        rows = job.run()
        if job.render:
            from taichi_dem.pictures.postprocess import post_process
            post_process(args.out, RUN_FILE, quiet=args.quiet)
    except SimulationError as exc:
        print(f"taichi-dem run: {exc}", file=sys.stderr)
        return exitcodes.SIMULATION
    except OSError as exc:
        if getattr(job.writer, "failed", None) is None and exc.errno not in _NO_ROOM:
            raise
        _stop_write_failed(args, job, exc)
    if not args.quiet:
        bad = [r["index"] for r in rows if not r["equilibrated"]]
        print(f"done: {len(rows)} load steps in {args.out}/{RUN_FILE}"
              + (f"; NOT equilibrated: load steps {bad}" if bad else ""), file=sys.stderr)
    return 0


def _stop_write_failed(args, job, exc: OSError) -> None:
    """One line on stderr (what failed, the last complete snapshot, that --resume continues),
    then ``os._exit(WRITE_FAILED)``: an HDF5 file whose write failed cannot be closed, and the
    interpreter would crash at exit (``storage.writer``)."""
    w = job.writer
    failed = w.failed if w is not None else None
    what = failed.strerror if failed else f"writing {exc.filename or args.out} failed: {exc.strerror}"
    if w is None or w.last is None:
        kept = f"{job.run_path} keeps no snapshot yet"
    else:
        step, kind, load_step = w.last
        kept = (f"{job.run_path} keeps {w.n_snapshots} complete snapshots, the last at step {step} "
                f"({kind}, load step {load_step + 1})")
    print(f"taichi-dem run: error: {what}; {kept}; make room, then `taichi-dem run {args.config} "
          f"--out {args.out} --resume` continues from it", file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(exitcodes.WRITE_FAILED)


def _summary(path: str, as_json: bool) -> int:
    """``taichi-dem summary RUN.h5 [--json]``: the load-step table (works on a live run)."""
    from taichi_dem.protocol.table import summary_json, summary_text
    from taichi_dem.storage.reader import RunReader

    with RunReader(path) as run:
        table = run.load_steps()
        head = f"{path}: {run.n_particles} discs, {run.n_snapshots} snapshots, {run.n_load_steps} load steps"
        for old in run.config_history:  # a resume with an extended program (protocol.resume)
            head += (f"\nresumed with a new config after {old['load_steps']} load steps "
                     f"({old['replaced']}; the earlier one is in the run file's config_history)")
    if as_json:
        for line in summary_json(table):
            print(line)
    else:
        print(summary_text(table, head), end="")
    return 0


def cells_command(run_path: str, as_json: bool, out: str | None) -> int:
    """``taichi-dem cells RUN.h5 [--json] [--out F]``: analyse, write the companion file, report.

    Prints one JSON object per load step with ``--json`` (``LoadStepCells.as_json``: every
    scalar, the tail fits as ``tail_*`` and ``tail_bond_*``, ``ba_by_order``; non-finite numbers
    as null), else a short table. Returns the exit status 0.
    """
    from taichi_dem.analysis.run_cells import write_run_cells   # scipy, h5py: lazy

    path, steps = write_run_cells(run_path, out)
    if as_json:
        for st in steps:
            print(json.dumps(st.as_json()))
    else:
        cols = ("load_step", "p_ext", "n_cells", "z", "c_mean", "euler", "area_residual_rel",
                "non_disc_faces", "aspect_ratio_mean", "ellipse_aspect_ratio_mean", "tail_xmin",
                "tail_alpha", "tail_p_gof", "tail_preferred")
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
        if args.command == "sweep":
            from taichi_dem.tools.sweep_run import sweep_command
            return sweep_command(args)
        if args.command == "ensemble":
            from taichi_dem.tools.ensemble import ensemble_command

            if args.steps and not args.effects:
                raise ValueError("--steps goes with --effects (the d of every load step)")
            return ensemble_command(args)
    except (ValueError, FileNotFoundError, FileExistsError, PermissionError) as exc:
        print(f"taichi-dem {args.command}: error: {exc}", file=sys.stderr)
        return exitcodes.BAD_INPUT
    return exitcodes.FAILED


if __name__ == "__main__":
    sys.exit(main())
