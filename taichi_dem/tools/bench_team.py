"""Does a team of CPU threads speed up the pair loop? (a measurement, not a test)

``python -m taichi_dem.tools.bench_team [--n 9000] [--reps 5000] [--relax 6000] [--threads 2]``

The persistent kernel (``engine/persistent.py``) runs at about the serial kernel's speed on two
threads on the development machine. This probe takes the step apart on the dense bench scene
(:mod:`.scenes`): the pair loop of the step kernels (``Simulation._pair_block`` over all listed
pairs, history frozen) is repeated ``reps`` times inside one team call, in three ways:

* ``one``: member 0 does every block, the other members leave at once (one busy thread);
* ``split``: each member does its share of the blocks (:meth:`Team.share`), no barrier at all;
* ``split_sync``: the same with the team's barrier after every pass (as in the step kernel);

plus ``sync`` (barrier rounds alone). Each row gives the wall microseconds per pass and the
process CPU seconds per wall second (how many threads were busy). The team is built on
``backend.threads = T`` for T = 1 and ``--threads``; ``split`` at T threads against ``one``
says how well the loop itself scales, with no dispatch and no barrier in the way.
"""

import argparse
import json
import resource
import sys
import time

import taichi as ti

from taichi_dem.engine import backend, persistent
from taichi_dem.engine.simulation import LANES, Simulation
from taichi_dem.tools.scenes import bench_config, relaxed_scene, start_servo

WAYS = ("sync", "one", "split", "split_sync")


@ti.kernel
def _passes(sim: ti.template(), pb: ti.template(), reps: ti.i32, way: ti.template()):
    """``reps`` passes of the pair loop on the team of ``sim`` (module docstring)."""
    team = sim.team
    team.start()
    ti.loop_config(parallelize=team.size)
    for k in range(team.size * persistent.SLOT):  # one member per task (engine/persistent.py)
        if k % persistent.SLOT == 0:
            t = k // persistent.SLOT
            nb = (sim.nl.npairs[None] + LANES - 1) // LANES
            b = team.share(t, nb)
            if ti.static(way == "one"):
                b = ti.Vector([0, nb]) if t == 0 else ti.Vector([0, 0])
            L = sim.box[None]
            rate = sim.rate[None]
            for rep in range(reps):
                if ti.static(way != "sync"):
                    for blk in range(b[1]):  # from 0, as in the step kernel
                        if blk >= b[0]:
                            sim._pair_block(pb, blk * LANES, 0.0, L, rate)
                if ti.static(way in ("sync", "split_sync")):
                    team.sync(rep)


def measure(n: int, threads: int, reps: int, relax: int) -> list[dict]:
    """One row per way on a team of ``threads`` (Taichi is initialised for it)."""
    state = relaxed_scene(n, relax, threads=threads).state()
    cfg = bench_config(n, "cpu", threads, "persistent")
    sim = Simulation(cfg, state.position, state.box, warn=lambda *a: None)
    if sim.kernel != "persistent":
        raise SystemExit(f"bench_team: no team of {threads} threads here "
                         f"({persistent.problem(threads)})")
    sim.set_state(state)
    start_servo(sim, cfg)
    sim.run(1)
    rows = []
    for way in WAYS:
        _passes(sim, sim.nl.pb, 2, way)  # compile
        r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
        _passes(sim, sim.nl.pb, reps, way)
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        cpu = r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime
        rows.append({"what": "team", "n": n, "threads": threads, "way": way, "reps": reps,
                     "us_per_pass": wall / reps * 1e6, "cpu_per_wall": cpu / wall,
                     "pairs_listed": int(sim.nl.npairs[None]), "compile": backend.compile_mode()})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m taichi_dem.tools.bench_team",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=9000)
    ap.add_argument("--reps", type=int, default=5000, help="passes of the pair loop per way")
    ap.add_argument("--relax", type=int, default=6000, help="servo steps of the scene (not timed)")
    ap.add_argument("--threads", type=int, default=2, help="the team measured beside one thread")
    args = ap.parse_args(argv)
    for key, low in (("n", 2), ("reps", 1), ("relax", 0), ("threads", 2)):
        if getattr(args, key) < low:
            ap.error(f"--{key} {getattr(args, key)}: need >= {low}")
    for th in (1, args.threads):
        for row in measure(args.n, th, args.reps, args.relax):
            print(json.dumps(row))
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
