"""Wall-clock stamps inside the persistent kernel: where each team member's step goes.

A measurement aid for ``taichi-dem bench --what phases`` (off in runs, where the stamps are not
compiled at all). Taichi kernels have no clock on the CPU, so every member calls libc's
``clock_gettime(CLOCK_MONOTONIC, p)`` through Taichi's external-call statement at the start of a
step and after each of its :data:`PHASES`; ``p`` points into a host buffer, one slot per
(member, step, stamp), that Python reads after the kernel call (:meth:`PhaseClock.collect`).
A stamp costs ~25 ns, ~0.5 us a step.

The function's address is compiled into the kernel, and it changes from process to process
(address-space randomisation): a kernel from Taichi's offline cache would call a stale address.
So a PhaseClock is refused unless the runtime was initialised with the cache off
(``backend.init(..., offline_cache=False)``). It relies on the CPU backend and on the external
call of Taichi 1.7 (the persistent kernel's own condition).
"""

from __future__ import annotations

import ctypes

import numpy as np
import taichi as ti
from taichi._lib import core as _ti_core
from taichi.lang import impl
from taichi.lang.expr import make_expr_group

from taichi_dem.engine import backend

# what a member does between two stamps (engine/simulation.py, Simulation._advance_persistent)
PHASES = ("kick_drift", "wait_1", "pairs", "wait_2", "kick_check", "wait_3", "end_of_step",
          "wait_4")
CLOCK_MONOTONIC = 1


def _clock_gettime() -> int:
    return ctypes.cast(ctypes.CDLL(None).clock_gettime, ctypes.c_void_p).value


@ti.data_oriented
class PhaseClock:
    """Stamps of ``members`` team members for up to ``steps`` steps of one kernel call; the
    totals over every collected call in :attr:`total_ns` (members, len(PHASES)), int64 ns."""

    def __init__(self, members: int, steps: int):
        live = backend.current()
        if live is None or live[0] != "cpu":
            raise ValueError("a PhaseClock needs Taichi on the CPU backend")
        if impl.current_cfg().offline_cache:
            raise ValueError("a PhaseClock needs Taichi initialised with offline_cache=False "
                             "(the kernel holds this process's address of clock_gettime)")
        backend.keep_alive(self)
        self.members, self.steps = int(members), int(steps)
        self.per_step = len(PHASES) + 1  # stamps a step: its start and the end of each phase
        self.address = _clock_gettime()
        # (member, step, stamp, [tv_sec, tv_nsec])
        self.stamps = np.zeros((self.members, self.steps, self.per_step, 2), dtype=np.int64)
        self.total_ns = np.zeros((self.members, len(PHASES)), dtype=np.int64)
        self.counted = 0  # steps in total_ns

    @property
    def base(self) -> int:
        """Host address of the stamp buffer (an i64 argument of the kernel)."""
        return self.stamps.ctypes.data

    @ti.func
    def stamp(self, base, t, step, k):
        """Stamp k of member t in step ``step`` of this call (a statement inside a kernel)."""
        slot = (ti.cast(t, ti.i64) * self.steps + step) * self.per_step + k
        impl.get_runtime().compiling_callable.ast_builder().insert_external_func_call(
            self.address, "", "", "", make_expr_group([ti.i32(CLOCK_MONOTONIC), base + 16 * slot]),
            make_expr_group([]), _ti_core.DebugInfo(impl.get_runtime().get_current_src_info()))

    def collect(self, done: int):
        """Add the first ``done`` steps of the last kernel call to the totals."""
        ns = self.stamps[:, :done, :, 0] * 1_000_000_000 + self.stamps[:, :done, :, 1]
        self.total_ns += np.diff(ns, axis=2).sum(axis=1)
        self.counted += done

    def per_step_us(self) -> np.ndarray:
        """Mean microseconds a step of each member in each phase, (members, len(PHASES))."""
        return self.total_ns / max(self.counted, 1) / 1e3
