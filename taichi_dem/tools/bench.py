"""``taichi-dem bench``: engine speed on the bench scenes (a measurement, not a test).

A scene (:mod:`taichi_dem.tools.scenes`: "dense" by default) is run under its servo for
``relax`` steps (not timed, once per N). Each measurement loads that state (with its tangential
history) into a fresh Simulation for one (threads, kernel) setting and times ``steps`` steps
(best of ``repeat``) after a warm-up of ``steps`` steps that also triggers every kernel
compilation. The compile time is the wall time of the first call (JIT; Taichi's offline cache
makes later runs faster). Every row is one JSON object with what is needed to compare runs on
other machines or days (CPU model, load average before and after, the date and the commit of
the code measured: :func:`source_version`).

* ``--kernel all``: serial, parallel and persistent rows for every thread count.
* ``--scaling``: N = 2000 ... 144,000 (:data:`SCALING_N`), with the steps scaled to ~constant
  particle-steps per measurement (:func:`scaled_steps`).
* ``--calibrate [FILE]``: both scenes at :data:`CALIBRATION_N` for every kernel and thread count;
  fits the step cost model (:mod:`taichi_dem.engine.cost`) and writes it to FILE (default
  ``engine.cost.default_path()``), which the run-time estimate reads.
* ``--what lammps``: the same relaxed state in LAMMPS (``bench_lammps.py``) beside our engine
  rows; ``--what cells`` and ``--what render`` run :mod:`.bench_cells` and :mod:`.bench_render`.
* ``--what estimate``: the step cost model and the run-time estimate against the start of real
  runs (:func:`check_estimate`) at each N.
* ``--what phases``: where the persistent kernel's step goes, per team member and phase
  (:func:`bench_phases`, CPU only).
* ``--what profile``: where a step kernel's time goes on any arch, task by task, by Taichi's
  kernel profiler (:func:`bench_profile`; the GPU's counterpart of ``phases``).
* ``--scene loose`` (engine, phases and profile): the loose start of an oedometer run instead
  of the dense packing (:mod:`taichi_dem.tools.scenes`).
* ``--sums serial|blocks`` (engine and profile): the parallel kernel's measurement sums and
  its list build's counting sorts and prefix sums (``backend.sums``; the default ``auto``:
  blocks on a GPU, serial on the CPU).
* ``--precision f64 f32`` (engine and profile): a row per precision from the same relaxed
  state; ``--arch cuda`` (or another GPU arch) times the GPU (rows name it: :func:`machine`).
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import time

import numpy as np

from taichi_dem.engine import cost
from taichi_dem.storage.durable import atomic_write_bytes
from taichi_dem.tools import bench_cells, bench_render
from taichi_dem.tools.bench_lammps import bench_lammps
from taichi_dem.tools.scenes import bench_config, relaxed_scene, start_servo

SCALING_N = (2000, 4500, 9000, 18000, 36000, 72000, 144000)
# 60 discs: the fixed cost of a step (launches, barriers, the Python of a rebuild), which the
# larger N alone leave to the fit's extrapolation (it came out 0 on the AMD guest, 2026-12-22)
CALIBRATION_N = (60, 250, 1000, 4000, 16000, 64000)
BLOCKS = 10  # timed blocks of check_estimate


def machine(arch: str = "cpu") -> str:
    """CPU model and CPU count of this machine (for the rows and the calibration file), after
    the GPU's name (``nvidia-smi``) when ``arch`` is not the CPU."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            model = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    cpu = f"{model}, {len(os.sched_getaffinity(0))} CPUs"
    return cpu if arch == "cpu" else f"{gpu_name()} ({arch}); {cpu}"


def gpu_name() -> str:
    """The first GPU's name and memory as ``nvidia-smi`` reports them, or "GPU (unnamed)"."""
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total,driver_version",
                              "--format=csv,noheader"], capture_output=True, text=True,
                             timeout=60, check=True).stdout.strip().splitlines()
    except (OSError, subprocess.SubprocessError):
        return "GPU (unnamed)"
    return out[0].strip() if out else "GPU (unnamed)"


def source_version(where: str | None = None) -> str | None:
    """The git commit ("abc1234"; "abc1234+dirty" when tracked files differ from it) of the
    checkout that holds ``where`` (default: this module's file), or None when that file is not
    tracked by git (an installed copy) or git is missing."""
    where = where or os.path.abspath(__file__)
    folder = os.path.dirname(where)

    def git(*args):
        return subprocess.run(["git", "-C", folder, *args], capture_output=True, text=True,
                              timeout=30, check=True).stdout.strip()
    try:
        git("ls-files", "--error-unmatch", os.path.basename(where))
        commit = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty else "")


def scaled_steps(n: int, steps: int, relax: int) -> tuple[int, int]:
    """(timed steps, relaxation steps) at N for a scaling series set by ``steps`` and ``relax``
    at N = 9000: the timed particle-steps stay ~constant (at least 300 steps), the relaxation
    shrinks above 9000 discs (at least 3000 steps)."""
    return max(300, steps * 9000 // n), max(3000, min(relax, relax * 9000 // n))


def bench_engine(state, threads=(1, 2), steps: int = 2000, repeat: int = 3, arch: str = "cpu",
                 kernels=("auto",), scene: str = "dense", reuse=None,
                 precision: str = "f64", sums: str = "auto") -> list[dict]:
    """One measurement dict per (thread count, kernel) on ``state`` (see module docstring), in
    ``precision``. ``reuse``: (Simulation, thread count) of one built for this N on the current
    backend (the relaxed scene's): the first row it fits (same threads, precision and serial
    or parallel kernel) runs on it instead of compiling a new one; its ``compile_s`` is then
    the first step alone. The clock stops after ``ti.sync()`` (a GPU runs kernels
    asynchronously)."""
    import taichi as ti

    from taichi_dem.engine import backend
    from taichi_dem.engine.simulation import Simulation

    n = state.n
    results = []
    for th in threads:
        for kernel in kernels:
            cfg = _with_sums(bench_config(n, arch, th, kernel, precision=precision), sums)
            live = backend.current()
            backend.init(arch, th, precision)
            reuse = reuse if live == backend.current() else None  # a new runtime: not valid
            load0 = os.getloadavg()[0]
            t0 = time.perf_counter()
            if reuse is not None and reuse[1] == th and reuse[0].kernel != "persistent" and \
                    reuse[0].kernel == cost.step_kernel(cfg.backend, n) and \
                    cfg.backend.sums == "auto":
                sim, reuse = reuse[0], None
            else:
                sim = Simulation(cfg, state.position, state.box, warn=lambda *a: None)
            sim.set_state(state)
            start_servo(sim, cfg, scene)
            sim.run(1)
            ti.sync()
            compile_s = time.perf_counter() - t0
            sim.run(steps)  # warm-up: list rebuilds and disc sorts compiled too
            best = math.inf
            r0 = sim.nl.rebuilds
            for _ in range(repeat):
                ti.sync()
                t = time.perf_counter()
                sim.run(steps)
                ti.sync()
                best = min(best, time.perf_counter() - t)
            c = sim.contacts()
            results.append({
                "what": "engine", "scene": scene, "n": n, "threads": th, "arch": arch,
                "precision": precision, "kernel_asked": kernel, "kernel": sim.kernel,
                "sums": sim.sums, "steps": steps,
                "steps_per_s": steps / best, "particle_steps_per_s": n * steps / best,
                "us_per_step": best / steps * 1e6, "compile_s": compile_s,
                "mean_contacts": 2 * len(c.pairs) / n, "pairs_listed": int(sim.nl.npairs[None]),
                "rebuilds_per_1000_steps": 1000 * (sim.nl.rebuilds - r0) / (repeat * steps),
                "packing_fraction": n * math.pi * cfg.physics.radius**2 / float(np.prod(sim.state(False).box)),
                "dt_s": sim.dt, "machine": machine(arch), "compile": backend.compile_mode(),
                "load_before": load0,
                "load_after": os.getloadavg()[0],
            })
    return results


def _with_sums(cfg, sums: str):
    """``cfg`` with backend.sums = ``sums`` where its kernel may take them (parallel or auto;
    the serial and persistent kernels always sum in one loop)."""
    return cfg if cfg.backend.kernel in ("serial", "persistent") else cfg.replace(backend={"sums": sums})


def bench_phases(state, threads=(1, 2), steps: int = 2000, repeat: int = 3,
                 scene: str = "dense", balances=("adaptive",)) -> list[dict]:
    """Where the persistent kernel's step goes (``engine/phase_clock.py``): for each thread
    count a fresh uncached runtime and a Simulation for each of ``balances`` (the team's split,
    ``backend.balance``), ``steps`` steps of warm-up, then ``repeat`` times ``steps`` timed
    steps from the same state with every member stamping the phases of every step, the
    Simulations taking turns (an A/B in the same minutes); the fastest of each (wall time) is
    kept, as in :func:`bench_engine`. One row per (thread count, balance, member): the mean
    microseconds a step in each phase (``PHASES``; a wait is the barrier after the phase before
    it), the wall time a step and the split at the end (member 0's fraction of each split
    phase, ``Team.split``); the neighbour-list rebuilds (inside the kernel call but between the
    stamped steps, or between calls when they sort) and the chunk starts are the difference
    between the wall time and the team's time."""
    from taichi_dem.engine import backend
    from taichi_dem.engine.phase_clock import PHASES, PhaseClock
    from taichi_dem.engine.simulation import Simulation

    n = state.n
    rows = []
    for th in threads:
        backend.init("cpu", th, bench_config(n, "cpu", th, "persistent").numerics.precision,
                     offline_cache=False)
        sims, warned = {}, []
        for balance in balances:
            cfg = bench_config(n, "cpu", th, "persistent", balance)
            clock = PhaseClock(th, cfg.numerics.chunk)
            sims[balance] = (Simulation(cfg, state.position, state.box, warn=warned.append,
                                        phase_clock=clock), clock, cfg)
            if sims[balance][0].kernel != "persistent":
                raise RuntimeError(f"bench --what phases: the persistent kernel does not run "
                                   f"here: {warned}")
        best = {b: (math.inf, None, 0) for b in balances}
        load0 = os.getloadavg()[0]
        for timed in range(repeat + 1):  # a warm-up (compiles every kernel), then the repeats
            for balance in balances:
                sim, clock, cfg = sims[balance]
                sim.set_state(state)
                start_servo(sim, cfg, scene)
                clock.total_ns[:] = 0
                clock.counted = 0
                t = time.perf_counter()
                sim.run(steps)
                wall = time.perf_counter() - t
                if timed and wall < best[balance][0]:
                    best[balance] = (wall, clock.per_step_us(), clock.counted)
        for balance in balances:
            wall, us, counted = best[balance]
            split = sims[balance][0].team.split()[:, 1].tolist() if th == 2 else None
            for m in range(th):
                rows.append({"what": "phases", "scene": scene, "n": n, "threads": th,
                             "balance": balance, "member": m, "steps": counted,
                             "repeat": repeat, "us_per_step_wall": wall / steps * 1e6,
                             "us_per_step_team": float(us[m].sum()),
                             **{f"{p}_us": float(us[m, i]) for i, p in enumerate(PHASES)},
                             "split": split, "unpinned": warned[0] if warned else None,
                             "machine": machine(), "load_before": load0,
                             "load_after": os.getloadavg()[0]})
    return rows


def bench_profile(state, threads=(1,), steps: int = 2000, arch: str = "cpu", kernels=("auto",),
                  scene: str = "dense", precision: str = "f64", repeat: int = 3,
                  sums: str = "auto") -> list[dict]:
    """Where a step kernel's time goes, by Taichi's kernel profiler (any arch; on the CPU the
    persistent kernel's phases are ``bench_phases``'s): for each (thread count, kernel) a fresh
    runtime with the profiler on, a Simulation loaded with ``state``, ``steps`` steps of warm-up,
    then ``repeat`` times ``steps`` profiled steps, of which the fastest (wall time) is kept
    (the profiler's runtime has its own kernel cache: a kernel first used in a repeat, the
    sorting rebuild say, compiles there). One row per Taichi task (an offloaded loop of a kernel: the
    profiler's name, e.g. ``_step_parallel_c128_3_kernel_3_range_for``): its launches and
    microseconds a step and its share of the tasks' total, then a row ``task = "(wall)"`` with
    the wall time a step (launch and Python costs are the difference). The profiler's timers
    slow the step; the engine rows are the speed."""
    import taichi as ti
    from taichi.lang import impl

    from taichi_dem.engine import backend
    from taichi_dem.engine.simulation import Simulation

    n = state.n
    rows = []
    for th in threads:
        for kernel in kernels:
            cfg = _with_sums(bench_config(n, arch, th, kernel, precision=precision), sums)
            backend.init(arch, th, precision, kernel_profiler=True)
            sim = Simulation(cfg, state.position, state.box, warn=lambda *a: None)
            sim.set_state(state)
            start_servo(sim, cfg, scene)
            sim.run(steps)  # warm-up: the step kernel compiled
            prog = impl.get_runtime().prog
            wall, tasks = math.inf, {}
            for _ in range(repeat):
                ti.sync()
                ti.profiler.clear_kernel_profiler_info()
                t = time.perf_counter()
                sim.run(steps)
                ti.sync()
                took = time.perf_counter() - t
                prog.sync_kernel_profiler()
                prog.update_kernel_profiler()
                if took < wall:
                    wall, tasks = took, {}
                    for rec in prog.get_kernel_profiler_records():
                        tasks.setdefault(rec.name, []).append(rec.kernel_time)  # ms
            total = sum(sum(v) for v in tasks.values())
            base = {"what": "profile", "scene": scene, "n": n, "threads": th, "arch": arch,
                    "precision": precision, "kernel_asked": kernel, "kernel": sim.kernel,
                    "sums": sim.sums, "steps": steps, "repeat": repeat, "machine": machine(arch)}
            for name, ms in sorted(tasks.items(), key=lambda kv: -sum(kv[1])):
                rows.append({**base, "task": name, "launches_per_step": len(ms) / steps,
                             "us_per_step": sum(ms) * 1e3 / steps,
                             "share": sum(ms) / total if total else None})
            rows.append({**base, "task": "(wall)", "launches_per_step": None,
                         "us_per_step": wall * 1e6 / steps, "share": None,
                         "tasks_us_per_step": total * 1e3 / steps})
            ti.profiler.clear_kernel_profiler_info()
    backend.init(arch, threads[0], precision)  # the profiler off again
    return rows


def calibrate(threads, kernels, arch: str = "cpu", steps: int = 2000, relax: int = 20000,
              sizes=None, emit=lambda rows: None) -> tuple[list[dict], cost.CostModel]:
    """Bench rows of both scenes at ``sizes`` (default :data:`CALIBRATION_N`) and the step cost
    model fitted to them; ``emit`` gets the rows of each N as they are measured."""
    rows = []
    for scene in ("dense", "loose"):
        for n in sizes or CALIBRATION_N:
            # below 250 discs the timed steps of 250 (a step there is mostly its fixed cost)
            s, r = scaled_steps(max(n, 250), steps, relax)[0], scaled_steps(n, steps, relax)[1]
            relaxed = relaxed_scene(n, r, arch, threads=threads[0], scene=scene)
            new = bench_engine(relaxed.state(), threads, s, arch=arch, kernels=kernels,
                               scene=scene, reuse=(relaxed, threads[0]))
            emit(new)
            rows += new
    return rows, cost.fit(rows, f"{machine()}, {time.strftime('%Y-%m-%d')}")


def check_estimate(n: int, threads: int, kernel: str, steps: int, arch: str = "cpu",
                   warm: int = 2000) -> dict:
    """The estimate's cost per step against a real run: the oedometer's initial state for N discs
    (:func:`~taichi_dem.protocol.initial.random_loose`) under the servo at the program's first
    pressure, ``warm`` steps (kernel compilation and first rebuilds: the start-up, reported), then
    ``steps`` timed steps of the compaction in :data:`BLOCKS` blocks: the cost per step is the
    median block's (a one-off cost, e.g. a kernel first compiled mid-run, shows in the mean and
    the slowest block instead). The ratio to the step cost model at the listed pairs
    measured checks the model; the ratio to the estimate's first load step (which assumes
    ``cost.PAIRS_PER_DISC["loose"]``) checks the estimate."""
    from taichi_dem.config import Config
    from taichi_dem.engine import backend
    from taichi_dem.engine.controller import rate_cap
    from taichi_dem.engine.simulation import Simulation
    from taichi_dem.protocol.initial import random_loose
    from taichi_dem.protocol.program import pressure_program

    cfg = Config().replace(system={"n": n}, backend={"arch": arch, "threads": threads,
                                                     "kernel": kernel})
    backend.init_from_config(cfg)
    s = cfg.system
    pos, box = random_loose(n, cfg.physics.radius, s.packing_fraction, s.aspect, s.seed)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    sim = Simulation(cfg, pos, box, warn=lambda *a: None)
    p_ext = pressure_program(cfg, sim.model.pull_off)[0]
    sim.set_servo(p_ext, rate_cap(p_ext, sim.model.mass, cfg.controller.max_inertial_number))
    sim.run(warm)
    start_up = time.perf_counter() - t0
    pairs0, r0 = int(sim.nl.npairs[None]), sim.nl.rebuilds
    blocks = []  # one-off costs (a kernel first compiled mid-run) land in one block
    nb = min(BLOCKS, steps)
    for b in range(nb):
        t = time.perf_counter()
        sim.run(steps * (b + 1) // nb - steps * b // nb)
        blocks.append(time.perf_counter() - t)
    per_step = float(np.median(blocks)) * nb / steps
    pairs = 0.5 * (pairs0 + int(sim.nl.npairs[None]))
    model = cost.load()
    found = model.step_cost(sim.kernel, threads)
    at_pairs = found[0].seconds(n, pairs) if found else math.nan
    at_loose = found[0].seconds(n, cost.PAIRS_PER_DISC["loose"] * n) if found else math.nan
    return {"what": "estimate", "n": n, "threads": threads, "kernel": sim.kernel, "arch": arch,
            "steps": steps, "warm_steps": warm, "start_up_s": start_up,
            "us_per_step_measured": per_step * 1e6, "us_per_step_mean": sum(blocks) / steps * 1e6,
            "slowest_block_s": max(blocks), "us_per_step_model": at_pairs * 1e6,
            "us_per_step_estimate": at_loose * 1e6, "ratio_to_model": per_step / at_pairs,
            "ratio_to_estimate": per_step / at_loose, "pairs_per_disc": pairs / n,
            "rebuilds_per_1000_steps": 1000 * (sim.nl.rebuilds - r0) / steps,
            "cost_model": model.measured_on, "machine": machine(), "load_before": load0,
            "load_after": os.getloadavg()[0]}


def _print(rows: list[dict], as_json: bool):
    for r in rows:
        if as_json:
            print(json.dumps(r))
        elif r["what"] == "engine":
            print(f"engine {r['scene']} n={r['n']} threads={r['threads']} kernel={r['kernel']}: "
                  f"{r['steps_per_s']:,.0f} steps/s, "
                  f"{r['particle_steps_per_s'] / 1e6:.1f} M particle-steps/s "
                  f"({r['us_per_step']:.0f} us/step), compile {r['compile_s']:.1f} s, "
                  f"mean contacts {r['mean_contacts']:.2f}, {r['pairs_listed']} listed pairs, "
                  f"{r['rebuilds_per_1000_steps']:.2f} rebuilds/1000 steps, load "
                  f"{r['load_before']:.1f}/{r['load_after']:.1f}")
        elif r["what"] == "cells":
            print(bench_cells.format_row(r))
        elif r["what"] == "render":
            print(bench_render.format_row(r))
        elif r["what"] == "estimate":
            print(f"estimate n={r['n']} threads={r['threads']} kernel={r['kernel']}: "
                  f"{r['us_per_step_measured']:.1f} us/step measured over {r['steps']} steps "
                  f"({r['pairs_per_disc']:.2f} listed pairs per disc), model "
                  f"{r['us_per_step_model']:.1f} (ratio {r['ratio_to_model']:.2f}), estimate "
                  f"{r['us_per_step_estimate']:.1f} (ratio {r['ratio_to_estimate']:.2f}); start-up "
                  f"{r['start_up_s']:.1f} s, mean {r['us_per_step_mean']:.1f} us/step, slowest block "
                  f"{r['slowest_block_s']:.3f} s, load {r['load_before']:.1f}/{r['load_after']:.1f}")
        elif r["what"] == "phases":
            from taichi_dem.engine.phase_clock import PHASES
            print(f"phases n={r['n']} threads={r['threads']} balance={r.get('balance')} "
                  f"member {r['member']}: "
                  + ", ".join(f"{p} {r[p + '_us']:.1f}" for p in PHASES)
                  + f" us/step; team {r['us_per_step_team']:.1f}, wall {r['us_per_step_wall']:.1f}")
        elif r["what"] == "profile":
            print(f"profile n={r['n']} {r['arch']} {r['precision']} threads={r['threads']} "
                  f"kernel={r['kernel']} {r['task']}: {r['us_per_step']:.2f} us/step"
                  + (f" ({r['share']:.1%}, {r['launches_per_step']:.3g} launches/step)"
                     if r["task"] != "(wall)" else
                     f" (the tasks {r['tasks_us_per_step']:.2f})"))
        elif r["what"] == "cost":
            print(f"cost {r['kernel']} threads={r['threads']}: {r['overhead_s'] * 1e6:.2f} us/step "
                  f"+ {r['per_disc_s'] * 1e9:.2f} ns/disc + {r['per_pair_s'] * 1e9:.2f} ns/pair")
        else:
            print(f"lammps n={r['n']} ranks={r['ranks']}: {r['steps_per_s']:,.0f} steps/s, "
                  f"{r['particle_steps_per_s'] / 1e6:.1f} M particle-steps/s "
                  f"({r['us_per_step']:.0f} us/step); pressure at the start "
                  f"{r['pressure_lammps']:.9g} N/m (taichi-dem, history cleared: "
                  f"{r['pressure_taichi_dem']:.9g}); per-disc force difference / F0: max "
                  f"{r['force_diff_max']:.2e}, rms {r['force_diff_rms']:.2e} (forces rms "
                  f"{r['force_rms']:.2e})")


def bench_command(args) -> int:
    """Run what ``args`` ask for, printing each row as soon as it is measured."""
    what = args.what
    threads = tuple(args.threads) if args.threads else (1, 2)
    kernels = cost.KERNELS if args.kernel == "all" else (args.kernel,)
    sizes = SCALING_N if args.scaling else args.n

    if what == "phases" and (args.arch != "cpu" or args.kernel not in ("auto", "persistent")):
        raise ValueError(f"--what phases times the persistent kernel on the CPU (--arch "
                         f"{args.arch}, --kernel {args.kernel}: leave both out)")
    sums = getattr(args, "sums", None) or "auto"
    if sums != "auto" and (what not in ("engine", "profile") or args.calibrate is not None):
        raise ValueError(f"--sums {sums} is for --what engine or profile")
    precisions = tuple(dict.fromkeys(getattr(args, "precision", None) or ("f64",)))
    if precisions != ("f64",) and (what not in ("engine", "profile") or args.calibrate is not None):
        raise ValueError(f"--precision {' '.join(precisions)} is for --what engine or profile "
                         f"(the other measurements run f64)")
    if args.balance != "adaptive" and (what != "phases" or args.calibrate is not None):
        raise ValueError(f"--balance {args.balance} is for --what phases (the other rows run "
                         f"the default, adaptive)")
    if args.scene != "dense" and (what not in ("engine", "phases", "profile")
                                  or args.calibrate is not None):
        raise ValueError(f"--scene {args.scene} is for --what engine, phases or profile (--calibrate times "
                         f"both scenes; the LAMMPS rows compare the dense one)")
    stamp = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "commit": source_version()}

    def emit(rows):
        _print([{**r, **{k: v for k, v in stamp.items() if k not in r}} for r in rows], args.json)
        sys.stdout.flush()

    if args.calibrate is not None:
        _, model = calibrate(threads, kernels, args.arch, args.steps, args.relax, emit=emit)
        path = args.calibrate or cost.default_path()
        atomic_write_bytes(path, (json.dumps(model.to_json(), indent=1) + "\n").encode())
        emit([{"what": "cost", **c, "file": str(path)} for c in model.to_json()["costs"]])
    elif what in ("engine", "all", "lammps", "profile"):
        for n in sizes:
            steps, relax = scaled_steps(n, args.steps, args.relax) if args.scaling else (args.steps, args.relax)
            relaxed = relaxed_scene(n, relax, args.arch, threads=threads[0], scene=args.scene)
            state = relaxed.state()
            for precision in precisions:
                if what == "profile":
                    emit(bench_profile(state, threads, steps, arch=args.arch, kernels=kernels,
                                       scene=args.scene, precision=precision, sums=sums))
                    continue
                emit(bench_engine(state, threads, steps, arch=args.arch, kernels=kernels,
                                  scene=args.scene, reuse=(relaxed, threads[0]),
                                  precision=precision, sums=sums))
            if what == "lammps":
                emit(bench_lammps(state, ranks=threads, steps=steps))
    if what == "phases":
        for n in sizes:
            state = relaxed_scene(n, args.relax, "cpu", threads=threads[0],
                                  scene=args.scene).state()
            balances = ("adaptive", "equal") if args.balance == "both" else (args.balance,)
            emit(bench_phases(state, threads, args.steps, scene=args.scene, balances=balances))
    if what == "estimate":
        for n in sizes:
            emit([check_estimate(n, th, k, args.steps, args.arch) for th in threads for k in kernels])
    if what in ("cells", "all"):
        emit(bench_cells.bench_cells())
    if what in ("render", "all"):
        emit(bench_render.bench_render())
    return 0
