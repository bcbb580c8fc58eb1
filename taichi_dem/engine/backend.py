"""Taichi initialisation, done explicitly (never at import).

``init`` may be called again with the same settings (no-op) or with new ones (Taichi is reset,
so every Simulation built before becomes invalid). It also sets numpy's BLAS and OpenMP thread
pools to one thread (threadpoolctl). Asking for an arch this machine does not
have is an error (:class:`ArchUnavailable`), not Taichi's silent fall-back to the CPU.

Compile mode: the environment variable ``TAICHI_DEM_COMPILE`` = ``optimized`` (the default) or
``fast``. ``fast`` turns off Taichi's control-flow-graph optimisation passes
(``cfg_optimization=False``): kernels compile about twice as fast and run slower (the serial
kernel at N = 9000: 6.7 M against 9.9 M particle-steps/s). The step kernels are bitwise the same
as each other within a mode, but the two modes agree only to rounding: Taichi compiles with fast
math (its default, kept), which lets LLVM reassociate sums and products (``reassoc`` in the
optimized IR: the stress sums become 4-lane reductions, for one) wherever the code it is given
allows, and the control-flow passes change that code (measured: an oedometer run of 40
discs, the same in both modes to its 3000th step, then ~1e-14 relative apart in its first load
step's pressure and ~1e-10 in its void ratio; with ``fast_math=False`` the modes agreed bitwise
and the serial kernel at N = 9000 ran 1.3x slower, 491-524 against 373-390 us per step). So a run
is reproduced bitwise only in the mode it ran in (runs, sweeps and benchmarks use the default;
a run's log names any other). The test suite, whose time is mostly compiling, uses ``fast``
(tests/conftest.py); tests/test_determinism.py and tests/test_compile_mode.py compare the
modes.
"""

from __future__ import annotations

import os

import taichi as ti
from taichi.lang import impl
from threadpoolctl import threadpool_limits

_current: tuple | None = None
_generation = 0  # ti.init calls so far: a new runtime (new pool threads) each
COMPILE_MODES = {"optimized": {}, "fast": {"cfg_optimization": False}}  # -> extra ti.init options


class ArchUnavailable(ValueError):
    """backend.arch names a device this machine does not have."""


def init(arch: str = "cpu", threads: int = 1, precision: str = "f64", *, debug: bool = False,
         offline_cache: bool = True, kernel_profiler: bool = False) -> None:
    """Initialise Taichi: arch "cpu" | "cuda" | "vulkan" | "gpu" (any GPU backend), CPU thread
    count, f64 | f32; ``offline_cache`` off for kernels that must not be cached
    (``phase_clock.py``); ``kernel_profiler``: Taichi times every task of every kernel launch
    (``bench --what profile``; slower). Raises :class:`ArchUnavailable` (and leaves Taichi uninitialised) when
    Taichi would run a GPU arch on the CPU because the device or driver is missing."""
    global _current, _generation
    mode = compile_mode()
    key = (arch, threads, precision, debug, mode) + (() if offline_cache else ("uncached",)) \
        + (("profiled",) if kernel_profiler else ())
    if _current == key:
        return
    archs = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan, "gpu": ti.gpu}
    if arch not in archs:
        raise ValueError(f"backend arch = {arch!r}: allowed {sorted(archs)}")
    if precision not in ("f64", "f32"):
        raise ValueError(f"precision = {precision!r}: allowed 'f64' or 'f32'")
    fp = ti.f64 if precision == "f64" else ti.f32
    kwargs = dict(arch=archs[arch], default_fp=fp, default_ip=ti.i32, debug=debug,
                  log_level=ti.WARN, offline_cache=offline_cache, kernel_profiler=kernel_profiler,
                  **COMPILE_MODES[mode])
    if arch == "cpu":
        kwargs["cpu_max_num_threads"] = threads
    # numpy's BLAS (OpenBLAS: pthreads that spin after each call) and any OpenMP pool run on one
    # thread, whatever ``threads``: the analysis in a run is not BLAS-bound, its sums then do
    # not depend on the thread or core count (determinism), and no pool spins beside the run.
    # With OpenBLAS's default (a thread per core) quick runs took 157-180 s alone and 191-199 s
    # two side by side on 2 cores, against 146-161 s with one (README "Sweeps")
    threadpool_limits(limits=1)
    _current = None
    ti.init(**kwargs)
    _generation += 1
    used = impl.current_cfg().arch
    if arch != "cpu" and used in (ti.x64, ti.arm64):
        ti.reset()
        raise ArchUnavailable(
            f"backend.arch = {arch!r}: Taichi finds no {'GPU' if arch == 'gpu' else arch} device "
            "or driver on this machine and would run on the CPU instead; use arch = 'cpu' (with "
            "backend.threads) or a machine that has the device")
    _current = key


def compile_mode() -> str:
    """The compile mode ``TAICHI_DEM_COMPILE`` asks for (module docstring); ValueError if unknown."""
    mode = os.environ.get("TAICHI_DEM_COMPILE", "").strip() or "optimized"
    if mode not in COMPILE_MODES:
        raise ValueError(f"environment variable TAICHI_DEM_COMPILE = {mode!r}: allowed "
                         f"{sorted(COMPILE_MODES)} (unset = 'optimized')")
    return mode


def init_from_config(cfg) -> None:
    init(cfg.backend.arch, cfg.backend.threads, cfg.numerics.precision)


# Taichi keys compiled template kernels by the identity of their object arguments (a weak
# reference for a data_oriented object); an object freed and replaced by a new one at the same
# address could pick up kernels compiled for the old fields. Simulations, neighbour lists and
# pair buffers are therefore kept alive for the life of the process.
_KEEP_ALIVE: list = []


def keep_alive(obj) -> None:
    """Keep a data_oriented object alive for the life of the process (see above)."""
    _KEEP_ALIVE.append(obj)


def current() -> tuple | None:
    """(arch, threads, precision, debug, compile mode) of the live Taichi runtime, then
    "uncached" and "profiled" where :func:`init` was asked so; None before :func:`init`."""
    return _current


def generation() -> int:
    """How many Taichi runtimes :func:`init` has started in this process: a runtime started again
    with the same :func:`current` has new pool threads, so what was learnt about the old ones
    (a team's self-test, its pinned threads) is keyed by this too."""
    return _generation
