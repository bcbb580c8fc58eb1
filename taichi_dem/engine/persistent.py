"""Persistent threads on the CPU: a team of T threads runs many steps inside one kernel call.

Why: each parallel ``for`` of Taichi's CPU backend costs ~50-150 us of thread-pool dispatch on
a small machine, and a step needs three of them: at N = 9000 (~300 us per step on one core) the
parallel kernel on 2 threads is slower than the serial kernel on one. The persistent kernel
(``Simulation._advance_persistent``) launches the pool once per chunk of steps; its members
meet at a spin barrier between the phases of a step instead.

How the team is formed (Taichi 1.7, CPU): the compiler pass ``make_cpu_multithreaded_range_for``
rewrites every parallel range-for into ``cpu_max_num_threads`` tasks, task t running the
iterations [t B, (t + 1) B) with B = max(ceil(range / threads), 512), and hands them to the
runtime's pool of ``cpu_max_num_threads`` workers. A loop over ``range(T * SLOT)`` with
SLOT = 512 and T = cpu_max_num_threads is therefore T tasks of exactly SLOT iterations; the first
iteration of each (``k % SLOT == 0``) is team member t = k // SLOT and the others do nothing.
Member t owns the t-th of T equal slices of the discs and of the pair blocks (:meth:`Team.share`).

The barrier (:meth:`Team.sync`) counts arrivals on one atomic 64-bit counter; round r is complete
when the counter reaches (r + 1) T, so the counter is its own generation number and the barrier
can be reused without a reset. Every read in the spin loop is an atomic read-modify-write
(sequentially consistent), which the compiler can neither hoist nor reorder.

Deadlock and its guard. A barrier waits for all T members: if one worker thread ever had to run
two members one after the other (fewer workers than tasks, another task split, a Taichi that
changed the pass), the first would wait forever. The persistent kernel therefore runs only when
(:func:`problem` returns None):

1. the live Taichi runtime is the CPU backend of Taichi 1.7 with the multithreading pass on and
   exactly T = ``backend.threads`` pool workers, and T is at most the CPUs this process may use
   (spinning on shared cores is slow, not wrong, but auto never asks for it);
2. a start-up self-test (:meth:`Team.self_test`, once per runtime and T) passes: the team meets
   at 1000 barriers, each member on its own worker thread, within a spin limit;
3. in the run every wait gives up after ``Team.spin_limit`` spins (a watchdog: ~1 minute on a
   2 GHz core; a healthy wait is microseconds): the waiting member marks the team aborted (the
   counter jumps by ABORT), every member leaves at its next barrier, and the Simulation restores
   the team's last restore point (the chunk start, or the state right after the team's last
   rebuild of the neighbour list, which member 0 keeps before the team meets again; a team cut
   short inside a rebuild gets the list of that point back, ``NeighborList.restore_previous``) and
   continues with the serial kernel, bitwise as if nothing had happened.

Once the self-test passed, the members' pool threads are pinned to a CPU each (``affinity.py``:
a member moved by the OS, or queued behind its team mate, stalls the team at every barrier);
where they cannot be identified the team runs unpinned and the Simulation warns why
(:func:`unpinned`).

The split (``backend.balance``). Every item of the three split phases of a step (the discs of
``kick_drift``, the pair blocks, the discs of ``kick_check``) is computed on its own and written
to its own slot; the sums over them are the gathers of ``kick_check``, each in a fixed order. So
who computes which item changes no bit, and the split may follow the team's speed: with
``"adaptive"`` (the default) member t's slice of phase k is [f_t, f_(t+1)) of its items, the
fractions f in :attr:`Team.bounds`; each member adds the spins it waited at the barrier after
each split phase to :attr:`Team.waited`, and every ``BALANCE_EVERY`` steps member 0, the only
member running at that point of a step (the others wait at the step's last barrier), moves each
boundary towards the member that waited less (:meth:`Team.rebalance`: a sign rule whose step
grows while the sign holds and halves when it flips, Rprop-like, so it needs no unit of time).
Why: a 2-vCPU guest's two vCPUs do not always run at one speed (measured at the paper's loose
start: one member 15-20 % slower in every phase, minutes later none), and with fixed halves the
team runs at its slower member's pace. ``"equal"`` keeps the halves of :meth:`Team.share`. The
rebuilds inside the team (``NeighborList.rebuild_team``) always split equally.

If 1 or 2 fails the Simulation warns and runs the serial kernel. The results never depend on the
kernel: the team computes every quantity with the serial kernel's expressions and every sum in
the serial kernel's order (tests/test_determinism.py).
"""

import os
import time

import numpy as np
import taichi as ti
from taichi.lang import impl

from taichi_dem.engine import affinity, backend

SLOT = 512  # iterations per task of the CPU range-for split (Taichi's minimal block range)
ABORT = 1 << 40  # added to the arrival counter when a member gives up waiting
RUN_SPINS = 1 << 31  # watchdog of a run: spins before a member gives up (~1 min at 2 GHz)
TEST_SPINS = 1 << 26  # the self-test's shorter watchdog (~1 s)
TESTED_TAICHI = (1, 7)  # the Taichi whose task split the team relies on

BALANCED = 3  # split phases of a step: kick_drift's discs, the pair blocks, kick_check's discs
BALANCE_EVERY = 16  # steps between two moves of the split (Team.rebalance)
MOVE_START, MOVE_MIN, MOVE_MAX = 1 / 128, 1 / 2048, 1 / 32  # a boundary's move, in fractions
DEAD_SPINS = 4  # a wait difference below this many spins a step moves nothing
MIN_SHARE = 0.25  # the least slice of a member, in units of an equal share 1 / T

PIN_DRILL_S = 0.02  # the least wall time of the drill that identifies the pool workers

_self_tests: dict[tuple, str | None] = {}
pinned: dict[tuple, dict] = {}  # per team_key: what pin_workers did (tests, notes)


@ti.data_oriented
class Team:
    """A team of ``size`` persistent threads: arrival counter, watchdog, members' records and the
    split of a step's work over them (``balance``: adaptive, module docstring)."""

    def __init__(self, size: int, spin_limit: int = RUN_SPINS, balance: bool = False):
        backend.keep_alive(self)
        self.size = int(size)
        self.balance = bool(balance)  # compile time: the adaptive split (module docstring)
        # member t's slice of split phase k: fractions [bounds[k, t], bounds[k, t + 1]) of it
        self.bounds = ti.field(ti.f64, (BALANCED, self.size + 1))
        self.waited = ti.field(ti.i64, (self.size, BALANCED))  # spins since the last move
        self.move = ti.field(ti.f64, (BALANCED, self.size + 1))  # each boundary's next move
        self.heading = ti.field(ti.i32, (BALANCED, self.size + 1))  # its last move's sign
        self.count = ti.field(ti.i64, ())  # barrier arrivals since start(); >= ABORT: aborted
        self.spin_limit = ti.field(ti.i64, ())  # spins a member waits before giving up
        self.done = ti.field(ti.i32, ())  # steps the team completed (member 0 writes it)
        self.worker = ti.field(ti.i32, self.size)  # worker thread of each member (self-test)
        self.spin_limit[None] = int(spin_limit)
        # fault injection for the tests (compile time; 0, off, in runs): the team aborts inside
        # a rebuild of the list, as if a watchdog had fired at the barrier after phase 1 ... 6
        # of NeighborList.rebuild_team, or (7) right after the new restore point was kept
        self.abort_in_rebuild = 0
        # and (member, rounds): that member runs this many rounds of a dependent multiply-add
        # (~1 ns each; the compiler cannot shorten the chain) an item of each split phase before
        # the barrier after it, as if its CPU were slower (tests of the adaptive split)
        self.drag = (0, 0)
        self._sink = ti.field(ti.f64, ())  # where the dragged member's chain ends
        self.equal_split()

    def equal_split(self):
        """Every split phase in T equal slices (the start of the adaptive split); no waits."""
        b = [[t / self.size for t in range(self.size + 1)] for _ in range(BALANCED)]
        self.bounds.from_numpy(np.array(b, dtype=np.float64))
        self.waited.fill(0)
        self.move.fill(MOVE_START)
        self.heading.fill(0)

    def split(self) -> np.ndarray:
        """The current fractions, (BALANCED, T + 1): row k the boundaries of split phase k."""
        return self.bounds.to_numpy()

    @ti.func
    def start(self):
        """Before the team's loop (a serial statement of the kernel): no arrivals yet."""
        self.count[None] = 0

    @ti.func
    def share(self, t, total):
        """Member t's slice [lo, hi) of ``total`` items, as ti.Vector([lo, hi])."""
        return ti.Vector([t * total // self.size, (t + 1) * total // self.size])

    @ti.func
    def slice(self, k, t, total):
        """Member t's slice [lo, hi) of the ``total`` items of split phase k, as
        ti.Vector([lo, hi]): the adaptive fractions, or :meth:`share` without ``balance``.
        Member 0 moves the fractions only while the others wait at a barrier, so in any one
        phase every member reads the same ones and the slices tile [0, total)."""
        got = self.share(t, total)
        if ti.static(self.balance):
            n = ti.cast(total, ti.f64)
            got = ti.Vector([ti.cast(ti.floor(n * self.bounds[k, t]), ti.i32),
                             ti.cast(ti.floor(n * self.bounds[k, t + 1]), ti.i32)])
        return got

    @ti.func
    def sync_after(self, r, t, k, items):
        """:meth:`sync` at the barrier after split phase k, in which member t did ``items``
        items, counting its wait there for :meth:`rebalance` (with ``balance``)."""
        if ti.static(self.drag[1] > 0):  # fault injection (tests), compiled out in runs
            if t == ti.static(self.drag[0]):
                x = self._sink[None]
                for _ in range(items * ti.static(self.drag[1])):
                    x = x * 0.999999 + 1e-6
                self._sink[None] = x
        got = self._wait(r)
        if ti.static(self.balance):
            self.waited[t, k] += got[1]
        return ti.cast(got[0], ti.i32)

    @ti.func
    def rebalance(self):
        """Move the split towards the members that wait less (member 0, while the others wait at
        a barrier; module docstring). Boundary b of phase k is between members b - 1 and b: if
        b - 1 waited more (it was faster) it moves up, giving b - 1 more items; by
        ``move[k, b]``, which grows 1.5x while the sign holds and halves when it flips
        (MOVE_MIN ... MOVE_MAX). Every slice keeps at least MIN_SHARE / T. The waits restart."""
        T = self.size
        floor = MIN_SHARE / T
        dead = ti.cast(DEAD_SPINS * BALANCE_EVERY, ti.i64)
        for k in ti.static(range(BALANCED)):
            for b in range(1, T):
                d = self.waited[b - 1, k] - self.waited[b, k]
                if d > dead or d < -dead:
                    sign = 1 if d > 0 else -1
                    step = self.move[k, b]
                    if self.heading[k, b] == sign:
                        step = ti.min(step * 1.5, MOVE_MAX)
                    elif self.heading[k, b] == -sign:
                        step = ti.max(step * 0.5, MOVE_MIN)
                    self.move[k, b] = step
                    self.heading[k, b] = sign
                    self.bounds[k, b] += sign * step
            for b in range(1, T):  # slices of at least `floor`, from both ends
                self.bounds[k, b] = ti.max(self.bounds[k, b], self.bounds[k, b - 1] + floor)
            for q in range(1, T):
                b = T - q
                self.bounds[k, b] = ti.min(self.bounds[k, b], self.bounds[k, b + 1] - floor)
            for t in range(T):
                self.waited[t, k] = 0

    @ti.func
    def sync(self, r):
        """Arrive at barrier round r (0, 1, 2, ... in every member) and wait for the whole team.
        Returns 1 if the team was aborted (by this member's watchdog or another's), else 0."""
        return ti.cast(self._wait(r)[0], ti.i32)

    @ti.func
    def _wait(self, r):
        """:meth:`sync`, returning ti.Vector([aborted, spins waited]) (i64)."""
        c = ti.atomic_add(self.count[None], 1) + 1
        target = (ti.cast(r, ti.i64) + 1) * self.size
        limit = self.spin_limit[None]
        spins = ti.i64(0)
        while c < target and spins < limit:
            c = ti.atomic_or(self.count[None], 0)  # an atomic read: reloaded every spin
            spins += 1
        aborted = ti.i64(0)
        if c >= ti.i64(ABORT):
            aborted = 1
        elif c < target:  # the watchdog: give up and release everyone
            self.abort()
            aborted = 1
        return ti.Vector([aborted, spins])

    @ti.func
    def abort(self):
        """Mark the team aborted (what a watchdog does): every member leaves at its next
        barrier."""
        ti.atomic_add(self.count[None], ti.i64(ABORT))

    def aborted(self) -> bool:
        """Whether the last team call was aborted by a watchdog."""
        return int(self.count[None]) >= ABORT

    @ti.kernel
    def _drill(self, rounds: ti.i32):
        self.start()
        ti.loop_config(parallelize=self.size)
        for k in range(self.size * SLOT):  # one member per task (module docstring)
            if k % SLOT == 0:
                t = k // SLOT
                self.worker[t] = ti.global_thread_idx()
                r = 0
                while r < rounds:
                    if self.sync(r) != 0:
                        break
                    r += 1

    def self_test(self, rounds: int = 1000) -> str | None:
        """Meet at ``rounds`` barriers under the current watchdog; None if the team worked, else
        what went wrong."""
        self._drill(rounds)
        if self.aborted():
            return (f"its {self.size} members did not all run at once (a barrier timed out after "
                    f"{int(self.spin_limit[None])} spins)")
        workers = sorted(int(w) for w in self.worker.to_numpy())
        if len(set(workers)) != self.size:
            return f"its {self.size} members ran on worker threads {workers}, not one each"
        return None

    def pin_workers(self) -> dict:
        """Pin the pool threads of the members to a CPU each (``affinity.py``). Returns
        {"tids", "cpus"} of what was pinned, or {"unpinned": why}."""
        rounds = 20_000
        while True:
            before = affinity.thread_cpu_times()
            t0 = time.perf_counter_ns()
            self._drill(rounds)
            wall = time.perf_counter_ns() - t0
            after = affinity.thread_cpu_times()
            if wall >= PIN_DRILL_S * 1e9 or rounds >= 1 << 26:
                break
            rounds *= 4
        if self.aborted():
            return {"unpinned": "the drill timed out"}
        tids = affinity.pick_workers(before, after, wall, self.size, exclude={os.getpid()})
        if isinstance(tids, str):
            return {"unpinned": tids}
        cpus = affinity.placement([affinity.last_cpu(t) for t in tids], os.sched_getaffinity(0))
        if isinstance(cpus, str):
            return {"unpinned": cpus}
        affinity.pin(tids, cpus)
        return {"tids": tids, "cpus": cpus}


def static_problem(threads: int) -> str | None:
    """Why the live Taichi runtime cannot host a team of ``threads`` members (condition 1 of the
    module docstring), or None."""
    live = backend.current()
    if live is None or live[0] != "cpu":
        return f"it needs the CPU backend (Taichi runs {live[0] if live else 'nothing'})"
    version = tuple(ti.__version__[:2])
    if version != TESTED_TAICHI:
        return (f"it relies on the task split of Taichi {TESTED_TAICHI[0]}.{TESTED_TAICHI[1]} "
                f"(this is Taichi {ti.__version__[0]}.{ti.__version__[1]})")
    cfg = impl.current_cfg()
    if not cfg.make_cpu_multithreading_loop:
        return "Taichi's make_cpu_multithreading_loop pass is off"
    if cfg.cpu_max_num_threads != threads:
        return (f"the Taichi runtime has {cfg.cpu_max_num_threads} CPU threads, backend.threads "
                f"= {threads}")
    cpus = len(os.sched_getaffinity(0))
    if threads > cpus:
        return f"backend.threads = {threads} is more than the {cpus} CPUs this process may use"
    return None


def problem(threads: int) -> str | None:
    """Why a team of ``threads`` members must not run here (conditions 1 and 2 of the module
    docstring), or None. The self-test, and the pinning of a team that passed it, run once per
    Taichi runtime and thread count."""
    found = static_problem(threads)
    if found is not None:
        return found
    key = team_key(threads)
    if key not in _self_tests:
        team = Team(threads, TEST_SPINS)
        _self_tests[key] = found = team.self_test()
        if found is None and threads > 1:  # a team of one runs on the calling thread
            pinned[key] = team.pin_workers()
    return _self_tests[key]


def unpinned(threads: int) -> str | None:
    """Why the team of ``threads`` members of the live runtime runs unpinned, or None (pinned,
    or no team was formed)."""
    return pinned.get(team_key(threads), {}).get("unpinned")


def team_key(threads: int) -> tuple:
    """The key of a team of ``threads`` members of the live runtime in :data:`pinned` and the
    self-test cache: the runtime's settings and its generation (``backend.generation``), since
    a runtime started again with the same settings has new, untested and unpinned pool threads
    (before this key, benchmarks that switched between 1 and 2 threads ran every later team of
    2 on such threads)."""
    return backend.current(), backend.generation(), threads
