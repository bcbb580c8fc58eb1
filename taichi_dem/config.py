"""Scene configuration: one TOML file per scene, loaded into frozen dataclasses (SI units).

Defaults are the paper's Tables 1 and 2 (docs/physics.md §1). Every value is
validated on load; a bad key, type or range raises :class:`ConfigError` naming the key, the value
and what is allowed, before any Taichi kernel is compiled.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A config key has a bad name, type or value."""


# ---- sections -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Physics:
    """Material and interaction parameters (paper Tables 1 and 2)."""

    radius: float = 5.0e-9  # R, disc radius, m
    density: float = 1500.0  # rho_s, particle density, kg/m^3
    hamaker: float = 2.0e-20  # A, Hamaker constant (mica/water/mica), J
    charge_density: float = 0.01  # sigma (rho_c in eq. 1), surface charge density, C/m^2
    permittivity: float = 80 * 8.85e-12  # epsilon of water, F/m
    debye_length: float = 0.304e-9  # 1/kappa, m (1 M NaCl)
    min_separation: float = 0.5e-9  # a_c, minimum separation, m
    # how a_c enters eq. 1 (docs/physics.md §2): "shift" evaluates it at g = max(h, 0) + a_c,
    # "cap" at g = max(h, a_c); same pull-off force F0, well depth 1.7e-20 vs 3.3e-20 J
    min_separation_rule: str = "shift"
    dlvo_cutoff: float = 5.0e-9  # h_cut, surface gap beyond which DLVO is zero, m
    kn: float = 0.1  # normal contact stiffness, N/m
    ks: float = 0.1  # tangential contact stiffness, N/m
    cn: float = 1.0e-8  # normal dashpot, N s/m
    cs: float = 1.0e-8  # tangential dashpot, N s/m
    friction: float = 0.5  # mu, Coulomb friction coefficient, -
    # normal force bounding friction, |f_t| <= mu max(f, 0) (docs/physics.md §2): "contact" = the
    # contact spring-dashpot force (an unloaded adhesive contact holds mu F0), "net" = contact +
    # DLVO force (no friction at zero net normal load)
    friction_bound: str = "contact"
    mass_model: str = "disc"  # "disc" (thickness t) or "sphere" (radius R)
    thickness: float = 1.0  # t, disc thickness for mass_model = "disc", m
    mass_scaling: float = 1.0  # multiplies mass and moment of inertia, -
    dlvo: bool = True  # DLVO term on (eq. 1)
    tangential: bool = True  # tangential spring-dashpot-slider on
    rotation: bool = True  # disc rotation integrated


@dataclass(frozen=True)
class System:
    """The initial state."""

    n: int = 9000  # number of discs
    packing_fraction: float = 0.15  # initial area fraction N pi R^2 / (Lx Ly), -
    aspect: float = 1.0  # Ly / Lx of the initial box, -
    seed: int = 1  # random seed of the initial placement
    initial_speed: float = 0.0  # rms initial speed, m/s (agitation; 0 = start at rest)


@dataclass(frozen=True)
class Numerics:
    """Integration and neighbour-search parameters."""

    dt: float = 0.0  # time step, s; 0 = dt_safety * stability limit
    dt_safety: float = 0.1  # fraction of the two-body stability limit used when dt = 0, -
    skin: float = 0.2  # Verlet skin as a fraction of R, -
    max_overlap: float = 1.0  # overlap / R that stops the run (blow-up guard), -
    pair_capacity: int = 8  # initial pair-buffer slots per disc (grows on overflow)
    dlvo_table: int = 2048  # DLVO force table samples on [0, h_cut] (0 = evaluate eq. 1 directly)
    precision: str = "f64"  # "f64" or "f32"
    sort_every: int = 20  # reorder discs by grid cell every this many neighbour rebuilds
    chunk: int = 200  # steps per kernel call between Python checks


@dataclass(frozen=True)
class Controller:
    """Isotropic stress servo on the box lengths (see controller.py)."""

    gain: float = 2.0  # strain rate per unit relative pressure error, in units of the rate cap
    max_inertial_number: float = 1e-3  # I = rate sqrt(m / p_ext) cap, -
    interval: int = 10  # steps between controller updates


@dataclass(frozen=True)
class Loading:
    """The stepwise program of external pressures (oedometer test)."""

    P_star: tuple[float, ...] = (0.02, 0.04, 0.08, 0.16, 0.32, 0.64, 1.28)  # p 2R / F0, -
    pressure: tuple[float, ...] = ()  # N/m; if given, replaces P_star
    pressure_tol: float = 0.01  # |p - p_ext| / p_ext, -
    kinetic_tol: float = 1e-4  # kinetic energy per disc / adhesion energy, -
    rate_tol: float = 0.02  # |box strain rate| / rate cap, -
    window: int = 2000  # steps all criteria must hold
    max_steps: int = 1_000_000  # step budget per load step (compaction included in the first)
    # hold test after each load step (docs/physics.md §4, where the defaults are measured):
    # servo off, box fixed, hold_steps steps (0 = no hold test); static = 1 when all three
    # changes are within their tolerances
    hold_steps: int = 10_000  # steps of the hold test
    hold_pressure_tol: float = 0.05  # allowed |p_after - p_before| / p_ext, -
    hold_z_tol: float = 0.01  # allowed |z_after - z_before| (mean coordination, all discs), -
    hold_displacement_tol: float = 1.0  # allowed largest disc displacement / R, -


@dataclass(frozen=True)
class Output:
    """What the run writes."""

    snapshot_every: int = 20_000  # steps between periodic snapshots (0 = only load steps)
    frame_every: int = 20_000  # steps between frames (0 = only load steps)
    frame_size: int = 1200  # frame width and height, px
    render: bool = True  # write frames, animation and figures


@dataclass(frozen=True)
class Backend:
    """Where kernels run. Selected here or on the command line, never at import."""

    arch: str = "cpu"  # "cpu", "cuda", "vulkan", "gpu"
    threads: int = 1  # CPU threads
    # step kernel: "serial" runs many steps inside one kernel call with serial loops (no launch
    # or thread-pool cost per step), "parallel" launches one kernel per step with parallel loops,
    # "persistent" (CPU only) runs many steps inside one call on a team of `threads` threads
    # meeting at spin barriers (engine/persistent.py), "auto" picks the measured fastest
    # (engine/backend.py step_kernel); all give bitwise the same results on the CPU
    kernel: str = "auto"
    # the persistent kernel's split of a step's work over its team: "adaptive" follows the
    # members' speeds (engine/persistent.py), "equal" keeps equal slices; the same results
    balance: str = "adaptive"
    # how the parallel kernel sums the stress and kinetic energy every controller.interval
    # steps: "serial" in one loop (one thread: the order, so the bits, of the serial and
    # persistent kernels), "blocks" over SUM_BLOCKS fixed slices of the pairs and discs in
    # parallel, then the slices' sums in order (deterministic; equal to "serial" to rounding
    # only), "auto" = blocks on a GPU arch, serial on the CPU (engine/simulation.py); and how
    # its neighbour list counts and sums its cells and pairs: in one thread, or ("blocks")
    # with integer atomics and block prefix sums (the same list either way, engine/neighbor.py)
    sums: str = "auto"


@dataclass(frozen=True)
class Config:
    physics: Physics = field(default_factory=Physics)
    system: System = field(default_factory=System)
    numerics: Numerics = field(default_factory=Numerics)
    controller: Controller = field(default_factory=Controller)
    loading: Loading = field(default_factory=Loading)
    output: Output = field(default_factory=Output)
    backend: Backend = field(default_factory=Backend)

    def replace(self, **sections: dict[str, Any]) -> "Config":
        """A copy with some keys changed: ``cfg.replace(physics={"friction": 10})``."""
        data = self.to_dict()
        for name, values in sections.items():
            if name not in data:
                raise ConfigError(f"unknown section [{name}]; allowed: {sorted(data)}")
            data[name].update(values)
        return from_dict(data)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {f.name: dataclasses.asdict(getattr(self, f.name)) for f in fields(self)}

    def to_toml(self) -> str:
        lines = []
        for section, values in self.to_dict().items():
            lines.append(f"[{section}]")
            for key, value in values.items():
                lines.append(f"{key} = {_toml_value(value)}")
            lines.append("")
        return "\n".join(lines)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)


# ---- validation -----------------------------------------------------------------------------

_POSITIVE = {
    "physics": ["radius", "density", "permittivity", "debye_length", "thickness", "mass_scaling"],
    "numerics": ["dt_safety", "skin", "max_overlap"],
    "controller": ["gain", "max_inertial_number"],
    "loading": ["pressure_tol", "kinetic_tol", "rate_tol", "hold_pressure_tol", "hold_z_tol",
                "hold_displacement_tol"],
}
_NON_NEGATIVE = {
    "physics": ["hamaker", "charge_density", "min_separation", "dlvo_cutoff", "kn", "ks", "cn",
                "cs", "friction"],
    "system": ["initial_speed"],
    "numerics": ["dt"],
}
_CHOICES = {
    ("physics", "mass_model"): ("disc", "sphere"),
    ("physics", "min_separation_rule"): ("shift", "cap"),
    ("physics", "friction_bound"): ("contact", "net"),
    ("numerics", "precision"): ("f64", "f32"),
    ("backend", "arch"): ("cpu", "cuda", "vulkan", "gpu"),
    ("backend", "kernel"): ("auto", "serial", "parallel", "persistent"),
    ("backend", "balance"): ("adaptive", "equal"),
    ("backend", "sums"): ("auto", "serial", "blocks"),
}
_MIN_INT = {
    ("system", "n"): 2, ("numerics", "pair_capacity"): 1, ("numerics", "sort_every"): 1,
    ("numerics", "chunk"): 1, ("numerics", "dlvo_table"): 0, ("controller", "interval"): 1, ("loading", "window"): 1,
    ("loading", "max_steps"): 1, ("loading", "hold_steps"): 0, ("output", "snapshot_every"): 0, ("output", "frame_every"): 0,
    ("output", "frame_size"): 16, ("backend", "threads"): 1, ("system", "seed"): 0,
}


def _check_type(section: str, key: str, value: Any, default: Any) -> Any:
    where = f"[{section}] {key} = {value!r}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: must be true or false")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: must be an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: must be a number")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where}: must be a string")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in value
        ):
            raise ConfigError(f"{where}: must be a list of finite numbers")
        return tuple(float(v) for v in value)
    raise AssertionError(f"no type rule for {section}.{key}")


def _check_section(section: str, obj: Any) -> None:
    for key in _POSITIVE.get(section, []):
        if not getattr(obj, key) > 0:
            raise ConfigError(f"[{section}] {key} = {getattr(obj, key)!r}: must be > 0")
    for key in _NON_NEGATIVE.get(section, []):
        if not getattr(obj, key) >= 0:
            raise ConfigError(f"[{section}] {key} = {getattr(obj, key)!r}: must be >= 0")
    for (sec, key), allowed in _CHOICES.items():
        if sec == section and getattr(obj, key) not in allowed:
            raise ConfigError(f"[{section}] {key} = {getattr(obj, key)!r}: allowed {allowed}")
    for (sec, key), lo in _MIN_INT.items():
        if sec == section and getattr(obj, key) < lo:
            raise ConfigError(f"[{section}] {key} = {getattr(obj, key)!r}: must be >= {lo}")


def _check_config(cfg: Config) -> None:
    s, n, ld = cfg.system, cfg.numerics, cfg.loading
    if not 0 < s.packing_fraction <= 0.5:
        raise ConfigError(f"[system] packing_fraction = {s.packing_fraction!r}: allowed 0 < phi <= "
                          "0.5 (random placement without overlap jams near 0.547)")
    if not 0.1 <= s.aspect <= 10:
        raise ConfigError(f"[system] aspect = {s.aspect!r}: allowed 0.1 .. 10")
    if n.dt_safety > 1:
        raise ConfigError(f"[numerics] dt_safety = {n.dt_safety!r}: must be <= 1 (fraction of the "
                          "stability limit)")
    for name, seq in (("P_star", ld.P_star), ("pressure", ld.pressure)):
        if any(v <= 0 for v in seq):
            raise ConfigError(f"[loading] {name} = {list(seq)!r}: every value must be > 0")
    if not ld.P_star and not ld.pressure:
        raise ConfigError("[loading] P_star = [] and pressure = []: give at least one load step")
    if cfg.backend.kernel == "persistent" and cfg.backend.arch != "cpu":
        raise ConfigError(f"[backend] kernel = 'persistent' with arch = {cfg.backend.arch!r}: the "
                          "persistent kernel runs on the CPU only (arch = 'cpu')")
    if cfg.backend.sums == "blocks" and cfg.backend.kernel in ("serial", "persistent"):
        raise ConfigError(f"[backend] sums = 'blocks' with kernel = {cfg.backend.kernel!r}: the "
                          "block sums are the parallel kernel's (kernel = 'parallel' or 'auto')")


def from_dict(data: dict[str, Any], source: str = "config") -> Config:
    """Build and validate a :class:`Config` from a nested dict (TOML layout)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: top level must be a table of sections")
    sections = {f.name: f for f in fields(Config)}
    built = {}
    for name in data:
        if name not in sections:
            raise ConfigError(f"{source}: unknown section [{name}]; allowed: {sorted(sections)}")
    for name, f in sections.items():
        cls = f.default_factory().__class__
        raw = data.get(name, {})
        if not isinstance(raw, dict):
            raise ConfigError(f"{source}: [{name}] must be a table, got {raw!r}")
        defaults = cls()
        allowed = {g.name for g in fields(cls)}
        values = {}
        for key, value in raw.items():
            if key not in allowed:
                raise ConfigError(f"{source}: unknown key [{name}] {key}; allowed: {sorted(allowed)}")
            values[key] = _check_type(name, key, value, getattr(defaults, key))
        obj = cls(**values)
        _check_section(name, obj)
        built[name] = obj
    cfg = Config(**built)
    _check_config(cfg)
    return cfg


def load(path: str | Path) -> Config:
    """Read a scene TOML file; errors name the file, the key, the value and what is allowed."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file {str(path)!r} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    try:
        return from_dict(data, source=str(path))
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None
