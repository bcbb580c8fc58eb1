"""Taichi initialisation, done explicitly (never at import).

``init`` may be called again with the same settings (no-op) or with new ones (Taichi is reset,
so every Simulation built before becomes invalid).
"""

from __future__ import annotations

import taichi as ti

_current: tuple | None = None


def init(arch: str = "cpu", threads: int = 1, precision: str = "f64", *, debug: bool = False) -> None:
    """Initialise Taichi: arch "cpu" | "cuda" | "vulkan" | "gpu", CPU thread count, f64 | f32."""
    global _current
    key = (arch, threads, precision, debug)
    if _current == key:
        return
    archs = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan, "gpu": ti.gpu}
    if arch not in archs:
        raise ValueError(f"backend arch = {arch!r}: allowed {sorted(archs)}")
    if precision not in ("f64", "f32"):
        raise ValueError(f"precision = {precision!r}: allowed 'f64' or 'f32'")
    fp = ti.f64 if precision == "f64" else ti.f32
    kwargs = dict(arch=archs[arch], default_fp=fp, default_ip=ti.i32, debug=debug,
                  log_level=ti.WARN, offline_cache=True)
    if arch == "cpu":
        kwargs["cpu_max_num_threads"] = threads
    ti.init(**kwargs)
    _current = key


def init_from_config(cfg) -> None:
    init(cfg.backend.arch, cfg.backend.threads, cfg.numerics.precision)


# Below this many discs the serial multi-step kernel beats the per-step parallel kernel on the
# CPU whatever the thread count: each parallel loop costs ~50-150 us of thread-pool dispatch here
# (README "Benchmark"; `taichi-dem bench --kernel parallel`).
PARALLEL_MIN_N = 50_000


def serial_kernel(backend_cfg, n: int) -> bool:
    """Whether a Simulation of n discs runs the serial multi-step kernel (config [backend])."""
    if backend_cfg.kernel != "auto":
        return backend_cfg.kernel == "serial"
    return backend_cfg.arch == "cpu" and (backend_cfg.threads == 1 or n < PARALLEL_MIN_N)


# Taichi keys compiled template kernels by the identity of their object arguments (a weak
# reference for a data_oriented object); an object freed and replaced by a new one at the same
# address could pick up kernels compiled for the old fields. Simulations, neighbour lists and
# pair buffers are therefore kept alive for the life of the process.
_KEEP_ALIVE: list = []


def keep_alive(obj) -> None:
    """Keep a data_oriented object alive for the life of the process (see above)."""
    _KEEP_ALIVE.append(obj)


def current() -> tuple | None:
    """(arch, threads, precision, debug) of the live Taichi runtime, or None."""
    return _current
