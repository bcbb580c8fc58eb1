"""The Simulation: Taichi fields and kernels of the cohesive-disc DEM in a periodic box.

The Simulation owns the particle state (positions, velocities, spins, forces, box and its strain
rate), the step kernels and the measurements; the neighbour list, with its cell grid, pair
buffer and skin test, is a :class:`~taichi_dem.engine.neighbor.NeighborList` of its own
(``self.nl``). Static parameters live in the :class:`~taichi_dem.engine.model.Model`; terms
switched off there (DLVO, tangential contact, rotation) are compiled out with ``ti.static``.
The servo gain and the :class:`~taichi_dem.engine.controller.EquilibriumCriteria` are read from
the config once, in ``__init__``, and enter the kernels as constants.

Order of one step (velocity Verlet, dt from the Model):

1. ``kick_drift`` (per disc): v += dt/2 F/m, w += dt/2 T/I; box *= s and x <- (x + v dt) * s,
   with s = 1 + rate dt the affine box scaling of this step (homogeneous remapping; v is the
   peculiar velocity); wrap x into the new box.
2. ``pair_forces`` (the pairs i < j of the neighbour list, in blocks of LANES pairs computed as
   SIMD vectors): minimum-image branch, gap h = r - 2R; DLVO (eq. 1 with the minimum separation
   of ``physics.min_separation_rule``, switched off smoothly at h_cut) plus, for h < 0, the normal
   spring-dashpot and the tangential spring-dashpot-slider with per-pair history (bound by the
   normal force of ``physics.friction_bound``; relative velocity includes the affine part
   rate * branch). Each pair writes its force on i and its torque into the list's pair buffer
   (no atomics).
3. ``kick_check`` (per disc): gathers the forces of its pairs from the pair buffer in a fixed
   order (the list's j-list, then its own pairs: atomic-free, deterministic); v += dt/2 F/m,
   w += dt/2 T/I; NaN / speed guards; predicts the next step's displacement since the list
   build and raises the rebuild flag if it exceeds the list's skin threshold.
4. ``end_of_step`` (serial): step and time counters; every ``controller.interval`` steps the
   stress tensor, kinetic energy (the test's leaves out free spins, ``controller.py``), the overlap guard, the stress servo (``controller.py``) and
   the equilibrium counter; the list's skin threshold for the new box and rate.

Three step kernels (``backend.kernel``; ``auto`` picks by thread count and N, ``engine/cost.py``):
the serial kernel loops over the steps of a chunk inside one call with serial loops (no per-step
launch or thread-pool cost); the parallel kernel is one call per step whose loops are parallel;
the persistent kernel runs the steps of a chunk inside one call on a team of ``backend.threads``
threads, each owning a slice of the discs and of the pair blocks, the phases 1-4 separated by a
spin barrier (``engine/persistent.py``: the team, its barrier and the guard against deadlock;
a watchdog restores the team's last restore point, the chunk start or its last rebuild, and
continues with the serial kernel). A chunk ends at its step count, when the neighbour list must
be rebuilt with a sort, on an error, or (if asked) when the equilibrium criteria have held for a
window. The rebuild (discs sorted by cell every ``numerics.sort_every`` rebuilds, tangential
history carried across) that sorts is done at the start of the next chunk; the serial and the
persistent kernels do a rebuild that does not sort inside the chunk, in one fused function
(``NeighborList.rebuild_fused``; on the team ``NeighborList.rebuild_team``, its loops split over
the members where their items are independent: the same loops, so the same bits), which saves
the return to Python, the chunk start and ~10 kernel launches per rebuild (a loose sample
rebuilds every ~40 steps). All three kernels give bitwise identical results on the CPU, on any
thread count: every quantity has one expression and every sum one order.

This module is over 500 lines: it is one ``@ti.data_oriented`` class whose step kernels, state
transfer and measurements all work on the same fields.
"""


import math

import numpy as np
import taichi as ti

from taichi_dem.config import Config
from taichi_dem.engine import backend, cost, persistent
from taichi_dem.engine.controller import EquilibriumCriteria, servo_rate
from taichi_dem.engine.forces import (dlvo_force, dlvo_force_tabulated, dlvo_table_np,
                                     friction_normal_force, normal_contact_force, tangential_force)
from taichi_dem.engine.model import Model, build_model, warn_stderr
from taichi_dem.engine.neighbor import BAD_BOX, OVERFLOW, REBUILT, NeighborList, min_image_inside
from taichi_dem.geometry import minimum_image, unit_tangent
from taichi_dem.state import Contacts, State

LANES = 8  # pairs per SIMD block in the pair loop (8: 192 us, 4: 217 us, 1: 366 us here)
SUM_BLOCKS = 1024  # slices of the pairs and of the discs in the block sums (backend.sums)
GUARD_OFF, GUARD_STOP, GUARD_LAST = 0, 1, 2  # the overlap guard of _pair_sums

STOP_REBUILD = 1
STOP_ERROR = 2
STOP_CALM = 4

ERR_NAN = 1
ERR_OVERLAP = 2
ERR_SPEED = 3
ERR_SUMS = 4
_ERR_TEXT = {
    ERR_NAN: "a position or velocity became NaN",
    ERR_OVERLAP: "an overlap exceeded numerics.max_overlap",
    ERR_SPEED: "a disc moved more than 0.05 R in one step (the integration is unstable)",
    ERR_SUMS: "internal error: a measuring step without its block sums (backend.sums = 'blocks'; "
              "the value is the step they were summed for)",
}


@ti.func
def _slice(b, count):
    """Start of slice b of ``count`` items in SUM_BLOCKS slices (b = SUM_BLOCKS: the end);
    in 64 bits (b * count overflows 32 from ~2 million items)."""
    return ti.cast(ti.cast(b, ti.i64) * count // SUM_BLOCKS, ti.i32)


class SimulationError(RuntimeError):
    """The run blew up or broke an invariant; ``state`` holds the last good state."""

    def __init__(self, message: str, state: State | None = None):
        super().__init__(message)
        self.state = state


def fresh_state(position, box, velocity=None, angular_velocity=None) -> State:
    """A new scene: position (N, 2) m, box (2,) m, velocity (N, 2) m/s and angular_velocity
    (N,) rad/s (at rest if not given), at step 0 and time 0, no box strain rate, no history."""
    n = len(position)
    return State(position=position, velocity=np.zeros((n, 2)) if velocity is None else velocity,
                 angular_velocity=np.zeros(n) if angular_velocity is None else angular_velocity,
                 box=box, rate=np.zeros(2))


@ti.data_oriented
class Simulation:
    """N equal discs in a doubly periodic box that can change size (see module docstring).

    ``position`` (N, 2) m inside [0, Lx) x [0, Ly), ``box`` (Lx, Ly) m, optional ``velocity``
    (N, 2) m/s and ``angular_velocity`` (N,) rad/s: a fresh scene (:func:`fresh_state`; load
    any other :class:`~taichi_dem.state.State` with :meth:`set_state`). Taichi must be
    initialised first (:func:`taichi_dem.engine.backend.init`).
    """

    def __init__(self, cfg: Config, position, box, velocity=None, angular_velocity=None,
                 model: Model | None = None, *, warn=warn_stderr, phase_clock=None):
        if backend.current() is None:
            raise RuntimeError("Taichi is not initialised: call taichi_dem.engine.backend.init(...) first")
        backend.keep_alive(self)
        self.model = md = model or build_model(cfg, warn=warn)
        position = np.asarray(position, dtype=np.float64)
        self.n = n = int(position.shape[0])
        if position.shape != (n, 2) or n < 2:
            raise ValueError(f"position has shape {position.shape}: need (N, 2) with N >= 2")
        self._check_box(np.asarray(box, dtype=np.float64))
        self._warn = warn
        arch = backend.current()[0]  # the arch Taichi runs on (the config's, or a test's)
        self.kernel = cost.step_kernel(cfg.backend, n, live_arch=arch)
        if self.kernel == "persistent":
            problem = persistent.problem(cfg.backend.threads)
            if problem is not None:
                warn(f"warning: the persistent kernel cannot run here: {problem}; using the serial "
                     "kernel (engine/persistent.py)")
                self.kernel = "serial"
            elif why := persistent.unpinned(cfg.backend.threads):
                warn(f"warning: the persistent kernel's threads run unpinned (slower, the same "
                     f"results): {why}")
        # engine/phase_clock.py (bench --what phases): stamps compiled into the persistent kernel
        self._clock = phase_clock
        self._clocked = phase_clock is not None  # compile time (Taichi scope has no "is")
        if phase_clock is not None and (self.kernel != "persistent" or phase_clock.steps < cfg.numerics.chunk):
            raise ValueError(f"a phase clock times the persistent kernel (this Simulation runs the "
                             f"{self.kernel} kernel) for up to {phase_clock.steps} steps a call "
                             f"(numerics.chunk = {cfg.numerics.chunk})")
        self.serial = self.kernel != "parallel"  # compile time: the other loops run serially
        self.fp = ti.f64 if cfg.numerics.precision == "f64" else ti.f32
        fp = self.fp
        # backend.sums: the parallel kernel's measurement in block sums (compile time)
        sums = cfg.backend.sums
        if sums == "auto":
            sums = "serial" if arch == "cpu" else "blocks"
        if sums == "blocks" and self.kernel != "parallel":
            warn(f"warning: backend.sums = 'blocks' is for the parallel kernel; the {self.kernel} "
                 "kernel sums in one loop")
            sums = "serial"
        self.sums = sums
        self.dt = md.dt
        self.interval = cfg.controller.interval  # steps between stress measurements
        self.gain = cfg.controller.gain  # servo gain, in units of the rate cap per relative error
        self.criteria = EquilibriumCriteria.from_config(cfg.loading)
        self.kinetic_max = self.criteria.kinetic_tol * md.energy_scale * n  # J, whole system
        self.sort_every = cfg.numerics.sort_every
        self.chunk = cfg.numerics.chunk
        # particle state
        self.position = ti.Vector.field(2, fp, n)  # m
        self.velocity = ti.Vector.field(2, fp, n)  # m/s (peculiar)
        self.omega = ti.field(fp, n)  # rad/s
        self.force = ti.Vector.field(2, fp, n)  # N
        self.torque = ti.field(fp, n)  # N m
        self.particle_id = ti.field(ti.i32, n)  # original id of internal slot
        self._good_x = ti.Vector.field(2, fp, n)  # state at the start of the current chunk
        self._good_v = ti.Vector.field(2, fp, n)
        self._good_w = ti.field(fp, n)
        self._good_id = ti.field(ti.i32, n)
        self._good_box = ti.Vector.field(2, fp, ())
        self._good_rate = ti.Vector.field(2, fp, ())
        self._good_step = ti.field(ti.i64, ())
        self._good_time = ti.field(ti.f64, ())
        if self.kernel == "persistent":  # the team's restore point, for the fallback
            self.team = persistent.Team(cfg.backend.threads,
                                         balance=cfg.backend.balance == "adaptive")
            self._team_x = ti.Vector.field(2, fp, n)
            self._team_v = ti.Vector.field(2, fp, n)
            self._team_w = ti.field(fp, n)
            self._team_f = ti.Vector.field(2, fp, n)
            self._team_t = ti.field(fp, n)
            self._team_box = ti.Vector.field(2, fp, ())
            self._team_rate = ti.Vector.field(2, fp, ())
            self._team_step = ti.field(ti.i64, ())
            self._team_time = ti.field(ti.f64, ())
            self._team_calm = ti.field(ti.i32, ())
            self._team_code = ti.field(ti.i32, ())  # code of the team's last inline rebuild
            self._team_inline = ti.field(ti.i32, ())  # inline rebuilds of the last team call
        self._tmp_v = ti.Vector.field(2, fp, n)
        self._tmp_s = ti.field(fp, n)
        self._tmp_i = ti.field(ti.i32, n)
        # box and global scalars
        self.box = ti.Vector.field(2, fp, ())  # (Lx, Ly), m
        self.rate = ti.Vector.field(2, fp, ())  # box strain rate dL/L/dt, 1/s
        self._stress = ti.Vector.field(3, ti.f64, ())  # (sxx, syy, sxy), N/m, compressive positive
        self._kinetic = ti.field(ti.f64, ())  # J, translational + rotational
        self._kinetic_test = ti.field(ti.f64, ())  # J, what the equilibrium test compares
        if md.free_spin:  # 1 where a touching pair of the disc is in net compression
            self._bearing = ti.field(ti.i32, n)
        self._p_ext = ti.field(ti.f64, ())  # N/m
        self._rate_max = ti.field(ti.f64, ())  # 1/s
        self._servo_on = ti.field(ti.i32, ())
        self._calm = ti.field(ti.i32, ())  # steps the equilibrium criteria have held
        self._step = ti.field(ti.i64, ())
        self._time = ti.field(ti.f64, ())  # s
        self._stop = ti.field(ti.i32, ())
        self._err = ti.field(ti.i32, ())
        self._err_value = ti.field(ti.f64, ())
        self._err_index = ti.field(ti.i32, ())
        if self.sums == "blocks":  # per slice: 3 stress sums of its pairs; 3 + 2 energies of
            self._part_pairs = ti.Vector.field(3, fp, SUM_BLOCKS)  # its discs; its last pair
            self._part_discs = ti.Vector.field(5, fp, SUM_BLOCKS)  # over the overlap guard
            self._part_over = ti.field(ti.i32, SUM_BLOCKS)  # (-1: none) and that overlap / R
            self._part_over_value = ti.field(ti.f64, SUM_BLOCKS)
            self._part_step = ti.field(ti.i64, ())  # the step the slices were summed for
        ntab = max(md.dlvo_table, 1)
        self.dlvo_table = ti.field(fp, ntab + 1)  # N, DLVO force at h = h_0 + k (h_cut - h_0) / n
        span = md.h_cut - md.dlvo_table_start
        self.inv_dh = ntab / span if span > 0 else 0.0  # 1/m
        if md.dlvo_table > 0:
            self.dlvo_table.from_numpy(dlvo_table_np(ntab, md.vdw, md.edl, md.kappa, md.a_c, md.h_on,
                                                     md.h_cut, md.min_separation_rule).astype(self._np_fp))
        if self.kernel == "persistent":  # (live, kept) pairs of the team's restore point
            self._team_discs = ((self.position, self._team_x), (self.velocity, self._team_v),
                                (self.omega, self._team_w), (self.force, self._team_f),
                                (self.torque, self._team_t))
            self._team_scalars = ((self.box, self._team_box), (self.rate, self._team_rate),
                                  (self._step, self._team_step), (self._time, self._team_time),
                                  (self._calm, self._team_calm))
        self.nl = NeighborList(n, md.r_list, md.skin, self.dt, fp, self.serial,
                               cfg.numerics.pair_capacity, LANES, blocks=self.sums == "blocks")
        self.set_state(fresh_state(position, box, velocity, angular_velocity))

    # ------------------------------------------------------------------ state in and out
    def _check_box(self, box):
        if box.shape != (2,) or not np.all(np.isfinite(box)) or np.any(box <= 0):
            raise ValueError(f"box = {box!r}: need two positive lengths (Lx, Ly) in m")
        if np.any(box < 2 * self.model.r_list):
            raise ValueError(
                f"box = {box.tolist()} m is smaller than 2 r_list = {2 * self.model.r_list:.4g} m "
                "(cut-off plus skin): minimum-image pairs would not be unique")

    def set_state(self, state: State):
        """Load a :class:`~taichi_dem.state.State` (original id order): discs, box, box strain
        rate, step, time and tangential history. Resets the equilibrium counter."""
        n = self.n
        if state.n != n:
            raise ValueError(f"state has {state.n} discs: this Simulation has N = {n}")
        box = state.box
        self._check_box(box)
        for name in ("position", "velocity", "angular_velocity"):
            arr = getattr(state, name)
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"state.{name}: shape {arr.shape}, need finite values (no NaN or inf)")
        position = np.mod(state.position, box)
        fp = self._np_fp
        self._import_discs(np.ascontiguousarray(position, fp), np.ascontiguousarray(state.velocity, fp),
                           np.ascontiguousarray(state.angular_velocity, fp))
        rate = state.rate
        self._import_scalars(float(box[0]), float(box[1]), float(rate[0]), float(rate[1]),
                             int(state.step), float(state.time))
        # history given in original ids -> "previous list" so the normal transfer applies
        self._load_history(state.history_pairs, state.history_displacement, position, box)
        self.nl.reset_rebuilds()  # the disc-sort schedule counts rebuilds since set_state
        self._pending_rebuild = False
        self._rebuild(sort=False, keep_old=True)
        self._compute_forces(self.nl.pb, 0)
        self._save_good()

    @property
    def _np_fp(self):
        return np.float64 if self.fp == ti.f64 else np.float32

    # The state goes in and out through these few kernels rather than a to_numpy / from_numpy /
    # [None] access per field: Taichi compiles each of those for its field, i.e. again for every
    # Simulation (~0.1 s each with a cold cache; ~25 of them per Simulation before). Copies of
    # the same dtype: the bits are those of the fields.
    @ti.kernel
    def _import_discs(self, x: ti.types.ndarray(), v: ti.types.ndarray(), w: ti.types.ndarray()):
        for i in range(self.n):
            self.position[i] = ti.Vector([x[i, 0], x[i, 1]])
            self.velocity[i] = ti.Vector([v[i, 0], v[i, 1]])
            self.omega[i] = w[i]
            self.particle_id[i] = i

    @ti.kernel
    def _import_scalars(self, b0: ti.f64, b1: ti.f64, r0: ti.f64, r1: ti.f64, step: ti.i64,
                        time: ti.f64):
        # the run's precision (f32: rounded to nearest, as the assignment would, but said)
        self.box[None] = ti.cast(ti.Vector([b0, b1]), self.box.dtype)
        self.rate[None] = ti.cast(ti.Vector([r0, r1]), self.rate.dtype)
        self._step[None] = step
        self._time[None] = time
        self._stop[None] = 0
        self._err[None] = 0
        self._calm[None] = 0
        self.nl.npairs[None] = 0

    @ti.kernel
    def _export_discs(self, x: ti.types.ndarray(), v: ti.types.ndarray(), w: ti.types.ndarray(),
                      f: ti.types.ndarray(), pid: ti.types.ndarray(), box_rate: ti.types.ndarray()):
        for i in range(self.n):
            for d in ti.static(range(2)):
                x[i, d] = self.position[i][d]
                v[i, d] = self.velocity[i][d]
                f[i, d] = self.force[i][d]
            w[i] = self.omega[i]
            pid[i] = self.particle_id[i]
        for d in ti.static(range(2)):
            box_rate[d] = self.box[None][d]
            box_rate[2 + d] = self.rate[None][d]

    @ti.kernel
    def _export_pairs(self, pb: ti.template(), k: ti.i32, pi: ti.types.ndarray(),
                      pj: ti.types.ndarray(), f: ti.types.ndarray(), xi: ti.types.ndarray()):
        for c in range(k):
            pi[c] = pb.pair_i[c]
            pj[c] = pb.pair_j[c]
            f[c, 0] = pb.force[c][0]
            f[c, 1] = pb.force[c][1]
            xi[c] = pb.xi[c]

    def _discs(self) -> dict:
        """The disc fields in internal slot order as float64 / int arrays (see above): position,
        velocity (N, 2), omega (N,), force (N, 2), pid (N,) original ids, box, rate (2,)."""
        n, fp = self.n, self._np_fp
        a = dict(position=np.empty((n, 2), fp), velocity=np.empty((n, 2), fp), omega=np.empty(n, fp),
                 force=np.empty((n, 2), fp), pid=np.empty(n, np.int32), box_rate=np.empty(4, fp))
        self._export_discs(a["position"], a["velocity"], a["omega"], a["force"], a["pid"],
                           a["box_rate"])
        out = {k: v.astype(np.float64) for k, v in a.items() if k not in ("pid", "box_rate")}
        out["pid"] = a["pid"]
        out["box"], out["rate"] = a["box_rate"][:2].astype(np.float64), a["box_rate"][2:].astype(np.float64)
        return out

    def _load_history(self, pairs, disp, position, box):
        """Hand a tangential history (pairs (H, 2) original ids, stretch vectors (H, 2) m) to the
        neighbour list as its previous list: scalar stretches along each pair's tangent."""
        i = np.minimum(pairs[:, 0], pairs[:, 1])
        j = np.maximum(pairs[:, 0], pairs[:, 1])
        xi = np.einsum("ij,ij->i", disp, unit_tangent(minimum_image(position[j] - position[i], box)))
        order = np.lexsort((j, i))
        self.nl.load_history(i[order], j[order], xi[order])

    def _order(self, pid):
        """inverse permutation: internal slot of each original id (``pid``: the slots' ids)."""
        inv = np.empty_like(pid)
        inv[pid] = np.arange(self.n, dtype=pid.dtype)
        return inv

    def state(self, history: bool = True) -> State:
        """Current state in original id order (copies); ``history=False`` leaves the tangential
        history empty (cheaper, e.g. for a frame)."""
        a = self._discs()
        inv = self._order(a["pid"])
        hp, hd = self.history(a) if history else (None, None)
        return State(position=a["position"][inv], velocity=a["velocity"][inv],
                     angular_velocity=a["omega"][inv], box=a["box"], rate=a["rate"],
                     step=self.step, time=self.time, history_pairs=hp, history_displacement=hd)

    @property
    def step(self) -> int:
        """Global step count."""
        return int(self._step[None])

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return float(self._time[None])

    @property
    def calm(self) -> int:
        """Steps the equilibrium criteria have held (a multiple of ``controller.interval``)."""
        return int(self._calm[None])

    @calm.setter
    def calm(self, steps: int):
        self._calm[None] = int(steps)

    def _pair_arrays(self, discs=None):
        """Listed pairs: (i, j) original ids, branch x_j - x_i (M, 2) m, force on i (M, 2) N,
        tangential stretch (M,) m. ``discs``: :meth:`_discs` of the current state, if at hand."""
        k = int(self.nl.npairs[None])
        a = self._discs() if discs is None else discs
        pid = a["pid"].astype(np.int64)
        m, fp = max(k, 1), self._np_fp
        pi, pj = np.empty(m, np.int32), np.empty(m, np.int32)
        f, xi = np.empty((m, 2), fp), np.empty(m, fp)
        self._export_pairs(self.nl.pb, k, pi, pj, f, xi)
        i, j = pid[pi[:k]], pid[pj[:k]]
        pos = a["position"][self._order(a["pid"])]
        return (i, j, minimum_image(pos[j] - pos[i], a["box"]), f[:k].astype(np.float64),
                xi[:k].astype(np.float64))

    def history(self, discs=None) -> tuple[np.ndarray, np.ndarray]:
        """Tangential history: (pairs (H,2) original ids i<j, stretch vectors (H,2) m)."""
        i, j, d, _, xi = self._pair_arrays(discs)
        keep = xi != 0
        i, j, xi, d = i[keep], j[keep], xi[keep], d[keep]
        swap = i > j  # reversing the pair flips the branch and t, not the scalar stretch xi
        d = np.where(swap[:, None], -d, d)
        i, j = np.minimum(i, j), np.maximum(i, j)
        order = np.lexsort((j, i))
        return np.stack([i, j], 1)[order], (xi[:, None] * unit_tangent(d))[order]

    def contacts(self) -> Contacts:
        """Touching pairs (gap < 0) with their forces, original ids, sorted by (i, j)."""
        i, j, d, f, _ = self._pair_arrays()
        r2 = np.einsum("ij,ij->i", d, d)
        touching = r2 < (2 * self.model.radius) ** 2
        i, j, f, d, r2 = i[touching], j[touching], f[touching], d[touching], r2[touching]
        n = d / np.sqrt(r2)[:, None]
        fn = -np.einsum("ij,ij->i", f, n)  # the force on i is -fn n + ft t
        ft = f[:, 1] * n[:, 0] - f[:, 0] * n[:, 1]
        swap = i > j  # reversing the pair flips the branch, n and t, not f_n or f_t (f on j is
        d = np.where(swap[:, None], -d, d)  # -f on i, along -t: the same scalar)
        i, j = np.minimum(i, j), np.maximum(i, j)
        order = np.lexsort((j, i))
        return Contacts(np.stack([i, j], 1)[order], fn[order], ft[order], d[order])

    def disc_forces(self) -> np.ndarray:
        """Total pair force on each disc (N, 2) N, original id order, from the last force
        evaluation (the last step's, or set_state's)."""
        a = self._discs()
        return a["force"][self._order(a["pid"])]

    def coordination(self) -> np.ndarray:
        """Number of touching neighbours of each disc (N,), original id order."""
        return self.contacts().coordination(self.n)

    def stress_tensor(self) -> np.ndarray:
        """2D stress (2, 2) N/m, compressive positive: contact + DLVO pairs + kinetic part."""
        self._measure()
        s = self._stress.to_numpy()
        return np.array([[s[0], s[2]], [s[2], s[1]]])

    def pressure(self) -> float:
        """Mean pressure p = tr(sigma)/2 (N/m)."""
        return float(np.trace(self.stress_tensor()) / 2)

    def kinetic_energy(self) -> float:
        """Translational + rotational kinetic energy (J)."""
        self._measure()
        return float(self._kinetic[None])

    def criterion_kinetic_energy(self) -> float:
        """The kinetic energy the equilibrium test compares (J): :meth:`kinetic_energy` without
        the spin of free spinners under the net friction bound (engine/controller.py)."""
        self._measure()
        return float(self._kinetic_test[None])

    def void_ratio(self) -> float:
        """e = (A_box - N pi R^2) / (N pi R^2)."""
        box = self.box.to_numpy()
        solid = self.n * math.pi * self.model.radius**2
        return float((box[0] * box[1] - solid) / solid)

    def max_overlap(self) -> float:
        """Largest overlap among listed pairs (m), 0 if none touch."""
        c = self.contacts()
        if len(c.pairs) == 0:
            return 0.0
        return float(2 * self.model.radius - np.sqrt(np.einsum("ij,ij->i", c.branch, c.branch)).min())

    # ------------------------------------------------------------------ driving
    def set_servo(self, p_ext: float | None, rate_max: float = 0.0):
        """Stress servo to the external pressure p_ext (N/m) with rate cap (1/s); None = off."""
        if p_ext is None:
            self._servo_on[None] = 0
        else:
            self._servo_on[None] = 1
            self._p_ext[None] = float(p_ext)
            self._rate_max[None] = float(rate_max)
        self._calm[None] = 0

    def set_rate(self, rate):
        """Prescribed box strain rate (rx, ry) (1/s) while the servo is off."""
        self.rate[None] = [float(r) for r in rate]

    def run(self, steps: int, stop_when_calm: bool = False) -> int:
        """Advance up to ``steps`` steps; returns the number done (fewer if calm was reached).

        A neighbour-list rebuild requested by the last chunk is done at the start of the next
        chunk (or call), so that the pair buffer, forces and stress seen between calls always
        belong to the same list.
        """
        done = 0
        while done < steps:
            if self._pending_rebuild:
                self._pending_rebuild = False
                self._rebuild(sort=(self.nl.rebuilds % self.sort_every == 0))
            self._save_good()
            want = min(self.chunk, steps - done)
            nl = self.nl
            r = nl.rebuilds % self.sort_every
            free = 0 if r == 0 else self.sort_every - r  # inline rebuilds before a sorting one
            if self.kernel == "persistent":
                self._keep_team_start(nl.pb)
                step0 = self.step
                got = self._advance_persistent(nl.pb, want, int(stop_when_calm),
                                               self._clock.base if self._clock else 0, nl.slot_j,
                                               nl.slots, nl.pb.capacity - nl.block, free)
                nl.rebuilds += int(self._team_inline[None])  # kept by a restore too
                if self.team.aborted():  # back to the last restore point (chunk start or the
                    self._leave_team()  # last inline rebuild), then the serial kernel
                    done += self.step - step0
                    continue
                k = int(got[0])
                if self._clock is not None:
                    self._clock.collect(k)
            elif self.kernel == "serial":
                got = self._advance_serial(nl.pb, nl.slot_j, want, int(stop_when_calm), nl.slots,
                                           nl.pb.capacity - nl.block, free)
                k = int(got[0])
                nl.rebuilds += int(got[1])
            else:
                got = (0, 0, REBUILT)
                k = 0
                step0 = self.step
                while k < want:
                    if self.sums == "blocks" and (step0 + k + 1) % self.interval == 0:
                        code = self._step_parallel_summed(self.nl.pb, int(stop_when_calm))
                    else:
                        code = self._step_parallel(self.nl.pb, int(stop_when_calm))
                    k += 1
                    if code != 0:
                        break
            if got[2] == OVERFLOW:  # an inline rebuild kept the old list, the new overflowed
                nl.finish_overflowed(self.position, self.box, self.rate)
                self._stop[None] = self._stop[None] & ~STOP_REBUILD
            done += k
            code = int(self._stop[None])
            self._stop[None] = 0
            if code & STOP_ERROR:
                self._raise_error()
            if code & STOP_REBUILD:
                self._pending_rebuild = True
            if stop_when_calm and (code & STOP_CALM):
                break
        return done

    def _raise_error(self):
        code, val, idx = int(self._err[None]), float(self._err_value[None]), int(self._err_index[None])
        last = self.last_good_state()
        msg = (f"simulation stopped at step {self.step}: {_ERR_TEXT.get(code, code)} "
               f"(value {val:.4g}, disc/pair {idx}; dt = {self.dt:.4g} s, stability limit "
               f"{self.model.dt_limit:.4g} s). The last good state (step {last.step}) is "
               "attached to this error and kept by the run loop.")
        raise SimulationError(msg, state=last)

    @ti.kernel
    def _save_good(self):
        """Keep the particle state at the start of a chunk (on the device, cheap) for errors."""
        ti.loop_config(serialize=self.serial)
        for i in range(self.n):
            self._good_x[i] = self.position[i]
            self._good_v[i] = self.velocity[i]
            self._good_w[i] = self.omega[i]
            self._good_id[i] = self.particle_id[i]
        self._good_box[None] = self.box[None]
        self._good_rate[None] = self.rate[None]
        self._good_step[None] = self._step[None]
        self._good_time[None] = self._time[None]

    @ti.func
    def _copy_restore_point(self, pb: ti.template(), keep: ti.template()):
        """The state the persistent kernel's fallback restores (disc state, forces, tangential
        history, box, rate, step, time, calm count): kept (``keep``) at a chunk start and again
        after each rebuild inside the team, so that it always belongs to the pair list in the
        buffer, or copied back."""
        ti.loop_config(serialize=True)
        for i in range(self.n):
            for live, kept in ti.static(self._team_discs):
                if ti.static(keep):
                    kept[i] = live[i]
                else:
                    live[i] = kept[i]
        ti.loop_config(serialize=True)
        for k in range(self.nl.npairs[None]):
            if ti.static(keep):
                pb.xi_saved[k] = pb.xi[k]
            else:
                pb.xi[k] = pb.xi_saved[k]
        for live, kept in ti.static(self._team_scalars):
            if ti.static(keep):
                kept[None] = live[None]
            else:
                live[None] = kept[None]

    @ti.kernel
    def _keep_team_start(self, pb: ti.template()):
        self._copy_restore_point(pb, True)

    @ti.kernel
    def _restore_team_point(self, pb: ti.template()):
        self._copy_restore_point(pb, False)
        self._stop[None] = 0
        self._err[None] = 0
        self.nl.update_threshold(self.box[None], self.rate[None])

    def _leave_team(self):
        """A team member's watchdog fired (engine/persistent.py): back to the team's last
        restore point, and the serial kernel from now on (the same bits)."""
        if self.nl.building[None]:  # cut short inside a rebuild: the list of the restore point
            self.nl.restore_previous(self.nl.pb)
        self._restore_team_point(self.nl.pb)
        self.kernel = "serial"
        self._warn(f"warning: a barrier of the persistent kernel timed out (a team member did not "
                   f"run within {int(self.team.spin_limit[None])} spins); continuing from step "
                   f"{self.step} with the serial kernel")

    def last_good_state(self) -> State:
        """The state saved at the start of the last chunk (original id order, no history)."""
        pid = self._good_id.to_numpy()
        inv = np.empty_like(pid)
        inv[pid] = np.arange(self.n, dtype=pid.dtype)
        return State(position=self._good_x.to_numpy().astype(np.float64)[inv],
                     velocity=self._good_v.to_numpy().astype(np.float64)[inv],
                     angular_velocity=self._good_w.to_numpy().astype(np.float64)[inv],
                     box=self._good_box.to_numpy().astype(np.float64),
                     rate=self._good_rate.to_numpy().astype(np.float64),
                     step=int(self._good_step[None]), time=float(self._good_time[None]))

    # ------------------------------------------------------------------ neighbour list
    def _rebuild(self, sort: bool, keep_old: bool = False):
        """Rebuild the neighbour list, first sorting the discs by cell if ``sort``; the
        tangential history is carried across (``keep_old``: set_state loaded the previous
        list)."""
        if self.serial and not sort and not keep_old:  # one kernel launch (NeighborList.rebuild)
            if self.nl.rebuild(self.position, self.box, self.rate) == BAD_BOX:
                self._check_box(self.box.to_numpy().astype(np.float64))  # raises, naming the box
                raise AssertionError("the fused rebuild refused a box that _check_box accepts")
            return
        box = self.box.to_numpy().astype(np.float64)
        self._check_box(box)
        if not keep_old:
            self.nl.keep_previous()
        if sort:
            order = self.nl.cell_order(self.position, self.box, box)
            self.nl.renumbered(order)
            self._permute(order)
        self.nl.build(self.position, self.box, self.rate, box)

    @ti.func
    def _reorder(self, field: ti.template(), tmp: ti.template(), order: ti.template()):
        ti.loop_config(serialize=self.serial)
        for k in range(self.n):
            tmp[k] = field[order[k]]
        ti.loop_config(serialize=self.serial)
        for k in range(self.n):
            field[k] = tmp[k]

    @ti.kernel
    def _permute(self, order: ti.template()):
        """Reorder discs: new slot k takes old slot order[k] (locality: discs sorted by cell)."""
        self._reorder(self.position, self._tmp_v, order)
        self._reorder(self.velocity, self._tmp_v, order)
        self._reorder(self.force, self._tmp_v, order)
        self._reorder(self.omega, self._tmp_s, order)
        self._reorder(self.torque, self._tmp_s, order)
        self._reorder(self.particle_id, self._tmp_i, order)

    # ------------------------------------------------------------------ step parts
    @ti.func
    def _box_scaling(self):
        """s = 1 + rate dt: this step's affine scaling of the box and the positions."""
        return 1.0 + self.rate[None] * self.dt

    @ti.func
    def _verlet_step(self, pb: ti.template()):
        """A step but its end: half kick, drift and box scaling, the pair forces, the gather,
        second half kick and guards (the serial and parallel kernels; the persistent kernel
        splits the same parts over its team)."""
        self._kick_drift_all()
        self._pair_forces_all(pb, self.dt)
        self._kick_check(pb, 0, self.n)

    @ti.func
    def _kick_drift_all(self):
        """Half kick, drift and the affine box scaling of this step (the box is updated here, so
        the pair loop sees the box the positions are in)."""
        s = self._box_scaling()
        L = self.box[None] * s
        self.box[None] = L
        self._kick_drift(0, self.n, s, L)

    @ti.func
    def _kick_drift(self, lo, hi, s, L):
        """Half kick and drift of discs lo .. hi - 1 with the box scaling s into the box L (m)."""
        dt = self.dt
        for i in range(lo, hi):
            v = self.velocity[i] + 0.5 * dt / self.model.mass * self.force[i]
            self.velocity[i] = v
            if ti.static(self.model.rotation):  # "=", not "+=": an atomic add in parallel loops
                self.omega[i] = self.omega[i] + 0.5 * dt / self.model.inertia * self.torque[i]
            x = (self.position[i] + v * dt) * s
            self.position[i] = x - L * ti.floor(x / L)

    @ti.func
    def _pair_block(self, pb: ti.template(), k0, hist_dt, L, rate):
        """Forces of the listed pairs k0 .. k0 + LANES - 1, computed as LANES-wide vectors.

        Every quantity is a ti.Vector with one lane per pair, so LLVM emits SIMD arithmetic
        (square root, division and the force laws, measured 1.9x faster than one pair at a
        time); the per-pair loads and stores are unrolled lane loops. The list is padded to
        whole blocks with a dummy pair (discs 0, 1) whose results nobody reads (a guarded store
        per lane cost 130 us per step). L: box (m); rate: box strain rate (1/s).
        Stores the force on i (N), the torque R f_t (N m, on both discs) and the tangential
        stretch (m) of each pair. Branch-free (``ti.select``)."""
        zero = ti.Vector([0.0] * LANES)  # default_fp is the run's precision (backend.init)
        dx, dy, vx, vy, spin, xi_old = zero, zero, zero, zero, zero, zero
        for c in ti.static(range(LANES)):
            k = k0 + c
            i = pb.pair_i[k]
            j = pb.pair_j[k]
            d = self.position[j] - self.position[i]
            v = self.velocity[j] - self.velocity[i]
            dx[c], dy[c], vx[c], vy[c] = d[0], d[1], v[0], v[1]
            if ti.static(self.model.rotation):
                spin[c] = self.omega[i] + self.omega[j]
            if ti.static(self.model.tangential):
                xi_old[c] = pb.xi[k]
        # minimum image: both discs lie in [0, L], so one conditional shift per axis is exact
        dx += ti.select(dx < -0.5 * L[0], L[0], 0.0) - ti.select(dx > 0.5 * L[0], L[0], 0.0)
        dy += ti.select(dy < -0.5 * L[1], L[1], 0.0) - ti.select(dy > 0.5 * L[1], L[1], 0.0)
        r2 = dx * dx + dy * dy
        r = ti.sqrt(r2)
        inv_r = r * (1.0 / r2)  # 1/r = r / r^2: the division runs beside the square root
        nx, ny = dx * inv_r, dy * inv_r  # unit normal i -> j; tangent t = (-ny, nx)
        h = r - 2.0 * self.model.radius
        fn_dlvo = zero
        if ti.static(self.model.dlvo and self.model.dlvo_table > 0):  # zero beyond h_cut
            fn_dlvo = dlvo_force_tabulated(h, self.dlvo_table, self.model.dlvo_table, self.inv_dh,
                                           self.model.dlvo_table_start)
        elif ti.static(self.model.dlvo):
            fn_dlvo = dlvo_force(h, self.model.vdw, self.model.edl, self.model.kappa, self.model.a_c,
                                 self.model.h_on, self.model.h_cut, self.model.min_separation_rule)
        touching = h < 0.0
        overlap = ti.max(-h, 0.0)
        vx += rate[0] * dx  # relative velocity incl. the affine part rate * branch
        vy += rate[1] * dy
        fn_contact = ti.select(touching, normal_contact_force(overlap, vx * nx + vy * ny,
                                                              self.model.kn, self.model.cn), 0.0)
        fn_total = fn_dlvo + fn_contact
        fx, fy = -fn_total * nx, -fn_total * ny
        ft, xi_new = zero, zero
        if ti.static(self.model.tangential):
            vt = vy * nx - vx * ny
            if ti.static(self.model.rotation):
                vt -= self.model.radius * spin
            f_bound = friction_normal_force(fn_contact, fn_dlvo, self.model.friction_bound)
            ft_c, xi_c = tangential_force(xi_old, vt, hist_dt, f_bound, self.model.ks,
                                          self.model.cs, self.model.mu)
            ft = ti.select(touching, ft_c, 0.0)
            xi_new = ti.select(touching, xi_c, 0.0)  # history deleted at separation
            fx -= ft * ny
            fy += ft * nx
        for c in ti.static(range(LANES)):
            k = k0 + c
            pb.force[k] = ti.Vector([fx[c], fy[c]])
            if ti.static(self.model.tangential):
                pb.xi[k] = xi_new[c]
            if ti.static(self.model.rotation):
                pb.torque[k] = self.model.radius * ft[c]

    @ti.func
    def _pair_forces_all(self, pb: ti.template(), hist_dt):
        """All pair forces into the pair buffer, one loop over blocks of LANES pairs (no sums
        here: the gather adds them per disc). Summing straight into both discs in the serial
        loop was measured slower (16.4 vs 14.9 ns per pair, one pair at a time: store-to-load
        chains) than writing the buffer and gathering."""
        L = self.box[None]
        rate = self.rate[None]
        npairs = self.nl.npairs[None]
        ti.loop_config(serialize=self.serial)
        for b in range((npairs + LANES - 1) // LANES):
            self._pair_block(pb, b * LANES, hist_dt, L, rate)

    @ti.func
    def _gather_one(self, pb: ti.template(), i):
        """Sum the pair forces of disc i in a fixed order: the pairs where it is second
        (k ascending), then its own (k ascending), i.e. k ascending overall."""
        F = ti.Vector([0.0, 0.0])
        T = 0.0
        for e in range(self.nl.jstart[i], self.nl.jstart[i + 1]):
            k = pb.jlist[e]
            F -= pb.force[k]
            if ti.static(self.model.rotation):
                T += pb.torque[k]
        for k in range(self.nl.pair_start[i], self.nl.pair_start[i + 1]):
            F += pb.force[k]
            if ti.static(self.model.rotation):
                T += pb.torque[k]
        self.force[i] = F
        self.torque[i] = T

    @ti.func
    def _kick_check(self, pb: ti.template(), lo, hi):
        """Gather, second half kick, NaN / speed guards, and the rebuild test (displacement since
        the list build after the next drift) of discs lo .. hi - 1."""
        dt = self.dt
        L = self.box[None]
        scale = L / self.nl.box_ref[None]
        vmax2 = (0.05 * self.model.radius / dt) ** 2
        for i in range(lo, hi):
            self._gather_one(pb, i)
            v = self.velocity[i] + 0.5 * dt / self.model.mass * self.force[i]
            self.velocity[i] = v
            if ti.static(self.model.rotation):  # as in _kick_drift: no atomic add
                self.omega[i] = self.omega[i] + 0.5 * dt / self.model.inertia * self.torque[i]
            v2 = v.dot(v)
            if not (v2 <= vmax2):  # also true for NaN
                self._err[None] = ERR_NAN if ti.math.isnan(v2) else ERR_SPEED
                self._err_value[None] = ti.sqrt(v2) * dt / self.model.radius
                self._err_index[None] = self.particle_id[i]
                self._stop[None] |= STOP_ERROR
            vn = v + 0.5 * dt / self.model.mass * self.force[i]
            dx = min_image_inside(self.position[i] - self.nl.x_ref[i] * scale, L) + vn * dt
            if dx.dot(dx) > self.nl.disp_thr2[None]:
                self._stop[None] |= STOP_REBUILD

    @ti.func
    def _pair_sums(self, pb: ti.template(), L, lo, hi, guard: ti.template()):
        """The stress sums (3,) N m (-sum of f d over the listed pairs lo .. hi - 1, in index
        order: compressive positive); under the net friction bound, the bearing flags of the
        discs of their touching pairs in net compression (each writes 1). The overlap guard
        (pairs closer than 2R - numerics.max_overlap): ``guard`` = GUARD_OFF none, GUARD_STOP
        the stop of each such pair, set in the loop (the serial sums: the loop the step kernels
        have always compiled, so the same bits on each), GUARD_LAST the last such pair and its
        overlap / R returned (-1: none; a slice of the block sums)."""
        sxx = 0.0
        syy = 0.0
        sxy = 0.0
        over = -1
        over_value = 0.0
        r_min2 = self._overlap_radius2()
        ti.loop_config(serialize=True)
        for k in range(lo, hi):
            d = min_image_inside(self.position[pb.pair_j[k]] - self.position[pb.pair_i[k]], L)
            if ti.static(guard == GUARD_STOP):
                if d.dot(d) < r_min2:
                    self._overlap_stop(k, (2.0 * self.model.radius - d.norm()) / self.model.radius)
            if ti.static(guard == GUARD_LAST):
                if d.dot(d) < r_min2:
                    over = k
                    over_value = (2.0 * self.model.radius - d.norm()) / self.model.radius
            f = pb.force[k]
            if ti.static(self.model.free_spin):  # touching, net normal force -f.n > 0
                if d.dot(d) < 4.0 * self.model.radius ** 2 and f.dot(d) < 0.0:
                    self._bearing[pb.pair_i[k]] = 1
                    self._bearing[pb.pair_j[k]] = 1
            sxx -= f[0] * d[0]
            syy -= f[1] * d[1]
            sxy -= 0.5 * (f[0] * d[1] + f[1] * d[0])
        return ti.Vector([sxx, syy, sxy]), over, over_value

    @ti.func
    def _disc_sums(self, lo, hi, s0):
        """``s0`` (3,) N m plus the kinetic part of the stress of discs lo .. hi - 1 in index
        order, their kinetic energy (J) without the spin of free spinners (engine/controller.py)
        and that spin (J)."""
        sxx = s0[0]
        syy = s0[1]
        sxy = s0[2]
        ke = 0.0
        ke_free = 0.0
        ti.loop_config(serialize=True)
        for i in range(lo, hi):
            v = self.velocity[i]
            sxx += self.model.mass * v[0] * v[0]
            syy += self.model.mass * v[1] * v[1]
            sxy += self.model.mass * v[0] * v[1]
            ke += 0.5 * self.model.mass * v.dot(v)
            if ti.static(self.model.rotation):
                spin = 0.5 * self.model.inertia * self.omega[i] ** 2
                if ti.static(self.model.free_spin):
                    if self._bearing[i] == 0:
                        ke_free += spin
                        spin = 0.0
                ke += spin
        return ti.Vector([sxx, syy, sxy]), ke, ke_free

    @ti.func
    def _overlap_radius2(self):
        """The squared centre distance (m^2) below which the overlap guard stops a run (-1:
        never, numerics.max_overlap >= 2R)."""
        r_min = 2.0 * self.model.radius - self.model.max_overlap
        return r_min * r_min if r_min > 0 else -1.0

    @ti.func
    def _overlap_stop(self, over, over_value):
        """The overlap guard's stop for pair ``over`` at ``over_value`` = overlap / R."""
        self._err[None] = ERR_OVERLAP
        self._err_value[None] = over_value
        self._err_index[None] = over
        self._stop[None] |= STOP_ERROR

    @ti.func
    def _store_measurement(self, L, s, ke, ke_free):
        """The measurement from its sums: stress (N/m) = s (3,) N m over the box area (L, m),
        the kinetic energy of the equilibrium test ke and the whole kinetic energy ke + ke_free
        (J)."""
        area = L[0] * L[1]
        self._stress[None] = ti.Vector([s[0] / area, s[1] / area, s[2] / area])
        self._kinetic_test[None] = ke
        self._kinetic[None] = ke + ke_free

    @ti.func
    def _measure_now(self, pb: ti.template(), guard: ti.template()):
        """Stress (N/m, compressive positive) and kinetic energy (J); serial sums, fixed order.
        With ``guard`` = GUARD_STOP (in the run) an overlap beyond numerics.max_overlap stops the
        run; GUARD_OFF between runs."""
        L = self.box[None]
        if ti.static(self.model.free_spin):
            ti.loop_config(serialize=True)
            for i in range(self.n):
                self._bearing[i] = 0
        s, _over, _value = self._pair_sums(pb, L, 0, self.nl.npairs[None], guard)
        s, ke, ke_free = self._disc_sums(0, self.n, s)
        self._store_measurement(L, s, ke, ke_free)

    @ti.func
    def _sum_slices(self, pb: ti.template()):
        """``_measure_now``'s sums over SUM_BLOCKS fixed slices of the pairs and of the discs,
        each slice in one task in index order (top-level loops: parallel; a GPU runs each slice
        on a thread of its own where the serial sums run on one thread for all). Free spinners:
        the bearing flags are cleared, set by the touching pairs, then read by the discs, in
        three loops."""
        L = self.box[None]
        npairs = self.nl.npairs[None]
        self._part_step[None] = self._step[None] + 1
        if ti.static(self.model.free_spin):
            for i in range(self.n):
                self._bearing[i] = 0
        for b in range(SUM_BLOCKS):
            s, over, over_value = self._pair_sums(pb, L, _slice(b, npairs),
                                                  _slice(b + 1, npairs), GUARD_LAST)
            self._part_pairs[b] = s
            self._part_over[b] = over
            self._part_over_value[b] = over_value
        for b in range(SUM_BLOCKS):
            s, ke, ke_free = self._disc_sums(_slice(b, self.n), _slice(b + 1, self.n),
                                             ti.Vector([0.0, 0.0, 0.0]))
            self._part_discs[b] = ti.Vector([s[0], s[1], s[2], ke, ke_free])

    @ti.func
    def _add_slices(self):
        """The slices' sums of ``_sum_slices`` added in slice order (pairs, then discs) into the
        stress and energies ``_measure_now`` sets; the overlap guard reports the last pair over
        it, as ``_measure_now`` does. A step without its slices summed is an internal error."""
        if self._part_step[None] != self._step[None]:
            self._err[None] = ERR_SUMS
            self._err_value[None] = ti.cast(self._part_step[None], ti.f64)
            self._err_index[None] = -1
            self._stop[None] |= STOP_ERROR
        L = self.box[None]
        s = ti.Vector([0.0, 0.0, 0.0])
        ke = 0.0
        ke_free = 0.0
        ti.loop_config(serialize=True)
        for b in range(SUM_BLOCKS):
            s += self._part_pairs[b]
            if self._part_over[b] >= 0:
                self._overlap_stop(self._part_over[b], self._part_over_value[b])
        ti.loop_config(serialize=True)
        for b in range(SUM_BLOCKS):
            p = self._part_discs[b]
            s += ti.Vector([p[0], p[1], p[2]])
            ke += p[3]
            ke_free += p[4]
        self._store_measurement(L, s, ke, ke_free)

    @ti.kernel
    def _measure_kernel(self, pb: ti.template()):
        self._measure_now(pb, GUARD_OFF)

    def _measure(self):
        self._measure_kernel(self.nl.pb)

    @ti.func
    def _end_of_step(self, pb: ti.template(), stop_calm, summed: ti.template()):
        """``summed``: the slices of this step were summed (``_sum_slices``), add them up."""
        dt = self.dt
        self._step[None] += 1
        self._time[None] += dt
        if self._step[None] % self.interval == 0:
            if ti.static(summed):
                self._add_slices()
            else:
                self._measure_now(pb, GUARD_STOP)
            s = self._stress[None]
            if self._servo_on[None] == 1:
                pe = self._p_ext[None]
                rm = self._rate_max[None]
                self.rate[None] = ti.cast(ti.Vector([
                    servo_rate(s[0], pe, self.gain, rm),
                    servo_rate(s[1], pe, self.gain, rm)]), self.fp)
                p = 0.5 * (s[0] + s[1])
                r = self.rate[None]
                ok = (ti.abs(p - pe) <= self.criteria.pressure_tol * pe
                      and self._kinetic_test[None] <= self.kinetic_max
                      and ti.max(ti.abs(r[0]), ti.abs(r[1])) <= self.criteria.rate_tol * rm)
                if ok:
                    self._calm[None] += self.interval
                else:
                    self._calm[None] = 0
                if stop_calm != 0 and self._calm[None] >= self.criteria.window:
                    self._stop[None] |= STOP_CALM
        self.nl.update_threshold(self.box[None], self.rate[None])
        if self.nl.disp_thr2[None] < 0:
            self._stop[None] |= STOP_REBUILD

    # ------------------------------------------------------------------ kernels
    @ti.kernel
    def _advance_serial(self, pb: ti.template(), slot_j: ti.template(), max_steps: ti.i32,
                        stop_calm: ti.i32, slots: ti.i32, capacity: ti.i32,
                        free: ti.i32) -> ti.types.vector(3, ti.i32):
        """Up to max_steps steps. A rebuild that falls inside the chunk and does not sort (at
        most ``free`` of them) is done here, between two steps, exactly as the next chunk would
        start with it (the same function, so the same bits) but without the return to Python.
        Returns (steps done, inline rebuilds, last rebuild code: OVERFLOW means the caller
        completes it)."""
        done = 0
        inline = 0
        last = REBUILT
        while done < max_steps:
            self._verlet_step(pb)
            self._end_of_step(pb, stop_calm, False)
            done += 1
            if self._stop[None] == STOP_REBUILD and inline < free and done < max_steps:
                last = self.nl.rebuild_fused(self.position, self.box, self.rate, slot_j, slots,
                                             pb, capacity)
                if last == REBUILT:
                    inline += 1
                    self._stop[None] = 0
            if self._stop[None] != 0:
                break
        return ti.Vector([done, inline, last])

    @ti.kernel
    def _advance_persistent(self, pb: ti.template(), max_steps: ti.i32, stop_calm: ti.i32,
                            clock: ti.i64, slot_j: ti.template(), slots: ti.i32,
                            capacity: ti.i32, free: ti.i32) -> ti.types.vector(3, ti.i32):
        """The serial kernel's steps on a team of threads (``engine/persistent.py``): member t
        kicks, drifts and gathers its slice of the discs and computes its slice of the pair
        blocks; the team's barrier separates the phases; member 0 updates the box and does the
        end of step. The rebuilds that do not sort (at most ``free``, as the serial kernel,
        between the same steps) run on the whole team (``NeighborList.rebuild_team``), after
        which member 0 keeps a new restore point for the fallback. Same expressions and sums as
        the serial kernel: the same bits.
        ``clock``: the stamp buffer of the phase clock (``engine/phase_clock.py``; 0 and not
        compiled in without one). Returns (steps done, inline rebuilds, last rebuild code)."""
        team = self.team
        team.start()
        self._team_inline[None] = 0
        self._team_code[None] = REBUILT
        ti.loop_config(parallelize=team.size)
        for k in range(team.size * persistent.SLOT):  # one member per task
            if k % persistent.SLOT == 0:
                t = k // persistent.SLOT
                done = 0
                inline = 0  # rebuilds inside this call
                r = 0  # barrier round
                while done < max_steps:
                    self._stamp(clock, t, done, 0)
                    s = self._box_scaling()
                    L = self.box[None] * s
                    d = team.slice(0, t, self.n)  # the split of each phase (persistent.py)
                    self._kick_drift(d[0], d[1], s, L)
                    self._stamp(clock, t, done, 1)
                    if team.sync_after(r, t, 0, d[1] - d[0]) != 0:
                        break
                    self._stamp(clock, t, done, 2)
                    if t == 0:  # nobody reads the box again before the next barrier
                        self.box[None] = L
                    rate = self.rate[None]
                    blocks = (self.nl.npairs[None] + LANES - 1) // LANES
                    b = team.slice(1, t, blocks)
                    # the loop from block 0 (not b[0]) to min(b[1], blocks) (not b[1]): with a
                    # runtime start, or an end LLVM cannot bound by the block count, the pair
                    # block ran 1.7-2x slower (its 8-lane loads not vectorised; measured)
                    for blk in range(ti.min(b[1], blocks)):
                        if blk >= b[0]:
                            self._pair_block(pb, blk * LANES, self.dt, L, rate)
                    self._stamp(clock, t, done, 3)
                    if team.sync_after(r + 1, t, 1, b[1] - b[0]) != 0:
                        break
                    self._stamp(clock, t, done, 4)
                    d = team.slice(2, t, self.n)
                    self._kick_check(pb, d[0], d[1])
                    self._stamp(clock, t, done, 5)
                    if team.sync_after(r + 2, t, 2, d[1] - d[0]) != 0:
                        break
                    self._stamp(clock, t, done, 6)
                    if t == 0:  # alone: the others wait at the next barrier
                        self._end_of_step(pb, stop_calm, False)
                        if ti.static(team.balance):
                            if self._step[None] % persistent.BALANCE_EVERY == 0:
                                team.rebalance()
                    self._stamp(clock, t, done, 7)
                    if team.sync(r + 3) != 0:
                        break
                    self._stamp(clock, t, done, 8)
                    r += 4
                    done += 1
                    # every member reads the stop flags here; member 0 clears them only after
                    # the next barrier (nobody writes them before the next step's kick_check)
                    stop = self._stop[None]
                    if stop == STOP_REBUILD and inline < free and done < max_steps:
                        got = self.nl.rebuild_team(team, t, r, self.position, self.box,
                                                   self.rate, slot_j, slots, pb, capacity)
                        r += got[1]
                        if got[2] != 0:  # aborted inside: the caller restores the old list
                            break
                        code = got[0]
                        if t == 0:
                            self._team_code[None] = code
                            if code == REBUILT:
                                self._copy_restore_point(pb, True)
                                self._team_inline[None] += 1
                                if ti.static(team.abort_in_rebuild == 7):
                                    team.abort()
                            elif code == OVERFLOW:  # the list stays the one of the restore
                                self.nl.undo_overflowed()  # point; the caller grows the buffers
                            self.nl.building[None] = 0  # the list matches the restore point
                        if team.sync(r) != 0:
                            break
                        r += 1
                        if code == REBUILT:
                            inline += 1
                            stop = 0
                            if t == 0:
                                self._stop[None] = 0
                    if stop != 0:
                        break
                if t == 0:
                    team.done[None] = done
        return ti.Vector([team.done[None], self._team_inline[None], self._team_code[None]])

    @ti.func
    def _stamp(self, clock, t, step, k):
        """Stamp k of member t in this call's step ``step`` (engine/phase_clock.py); nothing
        without a phase clock."""
        if ti.static(self._clocked):
            self._clock.stamp(clock, t, step, k)

    @ti.kernel
    def _step_parallel(self, pb: ti.template(), stop_calm: ti.i32) -> ti.i32:
        self._verlet_step(pb)
        self._end_of_step(pb, stop_calm, False)
        return self._stop[None]

    @ti.kernel
    def _step_parallel_summed(self, pb: ti.template(), stop_calm: ti.i32) -> ti.i32:
        """The parallel kernel's step that measures, under ``backend.sums = "blocks"`` (the run
        loop calls it for the steps that end on a multiple of controller.interval)."""
        self._verlet_step(pb)
        self._sum_slices(pb)
        self._end_of_step(pb, stop_calm, True)
        return self._stop[None]

    @ti.kernel
    def _compute_forces(self, pb: ti.template(), hist: ti.i32):
        """Forces at the current state without advancing time (history advanced if hist)."""
        self._pair_forces_all(pb, self.dt * hist)
        ti.loop_config(serialize=self.serial)
        for i in range(self.n):
            self._gather_one(pb, i)
