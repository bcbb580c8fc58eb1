"""Static model parameters derived from a :class:`~taichi_dem.config.Config` (SI units).

The Model holds what does not change during a run (Warp's Model/State split): mass, inertia,
force-law constants, cut-off and list radii, the time step and its stability limit. The
time-varying state (positions, velocities, box, contact history) lives in the Simulation.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

from taichi_dem.config import Config, ConfigError


@dataclass(frozen=True)
class Model:
    radius: float  # R, m
    mass: float  # disc mass (after mass scaling), kg
    inertia: float  # moment of inertia about the disc axis, kg m^2
    vdw: float  # A R / 12 (eq. 1 attraction prefactor), J m = N m^2
    edl: float  # 2 pi R sigma^2 / (kappa eps) (eq. 1 repulsion force prefactor), N
    kappa: float  # inverse Debye length, 1/m
    a_c: float  # minimum separation, m
    min_separation_rule: str  # "shift" | "cap": gap at which eq. 1 is evaluated (forces.dlvo_gap)
    friction_bound: str  # "contact" | "net": normal force bounding friction (forces.friction_normal_force)
    h_on: float  # DLVO switch start (gap), m
    h_cut: float  # DLVO cutoff (gap), m
    kn: float  # N/m
    ks: float  # N/m
    cn: float  # N s/m
    cs: float  # N s/m
    mu: float  # -
    dlvo: bool
    tangential: bool
    rotation: bool
    dt: float  # time step, s
    dt_limit: float  # two-body stability limit, s
    r_cut: float  # centre distance beyond which no pair force acts, m
    r_list: float  # neighbour-list radius r_cut + skin, m
    skin: float  # m
    max_overlap: float  # overlap that stops the run, m
    dlvo_table: int  # samples of the tabulated DLVO force (0 = direct evaluation)
    pull_off: float  # F0: net attraction at contact (eq. 1 at h = a_c), N
    adhesion_energy: float  # work to separate an adhesive pair at rest to h_cut, J (0 without DLVO;
    #                         it follows min_separation_rule through the well depth)

    @property
    def delta0(self) -> float:
        """Equilibrium overlap of an unloaded adhesive pair, F0 / k_n (m)."""
        return self.pull_off / self.kn if self.kn > 0 else math.inf

    @property
    def energy_scale(self) -> float:
        """Energy (J) the equilibrium test compares kinetic energy per disc with.

        The adhesion energy with DLVO on; without it, the elastic energy of a contact at an
        overlap of 1 % of R, 0.5 k_n (0.01 R)^2.
        """
        return self.adhesion_energy if self.adhesion_energy > 0 else 0.5 * self.kn * (0.01 * self.radius) ** 2

    @property
    def free_spin(self) -> bool:
        """Whether a touching disc can spin without torque (the net friction bound with
        rotation and tangential forces on; engine/controller.py, free spinners): the equilibrium
        test then leaves such spins out (compiled in only here)."""
        return self.friction_bound == "net" and self.rotation and self.tangential

    @property
    def dlvo_table_start(self) -> float:
        """First sampled gap of the DLVO table (m): 0, or a_c under the "cap" rule."""
        from taichi_dem.engine.forces import dlvo_table_start  # numpy twins, no Taichi needed

        return dlvo_table_start(self.a_c, self.min_separation_rule)

    @property
    def pressure_scale(self) -> float:
        """F0 / (2R): the pressure (N/m) at which the reduced pressure P* = 1."""
        return self.pull_off / (2 * self.radius)


def mass_and_inertia(cfg: Config) -> tuple[float, float]:
    """Disc mass (kg) and moment of inertia (kg m^2) for the configured mass model."""
    p = cfg.physics
    R = p.radius
    if p.mass_model == "disc":  # per thickness t (2D convention, t = 1 m by default)
        m = p.density * math.pi * R**2 * p.thickness
        inertia = 0.5 * m * R**2
    else:  # a sphere of radius R
        m = p.density * 4.0 / 3.0 * math.pi * R**3
        inertia = 0.4 * m * R**2
    return m * p.mass_scaling, inertia * p.mass_scaling


def damped_limit(k: float, c: float, m_eff: float) -> float:
    """Stability limit of explicit Verlet for a damped spring: (2/w)(sqrt(1+z^2) - z) (s)."""
    if k <= 0:
        return 2.0 * m_eff / c if c > 0 else math.inf
    w = math.sqrt(k / m_eff)
    zeta = c / (2.0 * math.sqrt(m_eff * k))
    return 2.0 / w * (math.sqrt(1.0 + zeta**2) - zeta)


def stability_limit(cfg: Config) -> float:
    """Two-body stability limit (s) over the normal and, if on, tangential contact modes.

    Normal mode: effective mass m/2. Tangential mode of two rolling discs: the contact point
    accelerates by f_t (2/m + 2R^2/I), i.e. effective mass m / (2 (1 + m R^2 / I)).
    """
    p = cfg.physics
    m, inertia = mass_and_inertia(cfg)
    limits = [damped_limit(p.kn, p.cn, m / 2)]
    if p.tangential:
        rot = (m * p.radius**2 / inertia) if p.rotation else 0.0
        limits.append(damped_limit(p.ks, p.cs, m / (2 * (1 + rot))))
    return min(limits)


def dlvo_constants(cfg: Config) -> tuple[float, float, float]:
    """(vdw, edl, kappa) of eq. 1: F(g) = -vdw/g^2 + edl exp(-kappa g)."""
    p = cfg.physics
    kappa = 1.0 / p.debye_length
    vdw = p.hamaker * p.radius / 12.0
    edl = 2.0 * math.pi * p.radius * p.charge_density**2 / (kappa * p.permittivity)
    return vdw, edl, kappa


def warn_stderr(message: str) -> None:
    print(message, file=sys.stderr)


def build_model(cfg: Config, *, warn=warn_stderr) -> Model:
    """Derive the Model; a user dt above the stability limit is refused (ConfigError)."""
    p, n = cfg.physics, cfg.numerics
    R = p.radius
    m, inertia = mass_and_inertia(cfg)
    vdw, edl, kappa = dlvo_constants(cfg)
    limit = stability_limit(cfg)
    if not math.isfinite(limit):
        raise ConfigError("[physics] kn = ks = 0 with no damping: no contact time scale, set dt")
    if n.dt > 0:
        if n.dt > limit:
            raise ConfigError(
                f"[numerics] dt = {n.dt:.4g} s: above the stability limit {limit:.4g} s of the "
                f"contact springs (mass {m:.4g} kg); use dt <= {n.dt_safety * limit:.4g} s "
                f"(dt_safety = {n.dt_safety}) or set dt = 0 for the automatic step")
        dt = n.dt
    else:
        dt = n.dt_safety * limit
    if dt > 0.2 * limit:  # stable for two discs, but measured inaccurate / unstable in packings
        warn(f"warning: dt = {dt:.4g} s is {dt / limit:.2f} of the two-body stability limit "
             f"{limit:.4g} s: the restitution error is several % (3.9 % measured at 0.2) and dense "
             "packings blow up near 0.4 (taichi-dem study); the default is 0.1")
    h_cut = p.dlvo_cutoff if p.dlvo else 0.0
    if p.dlvo and h_cut <= 0:
        raise ConfigError("[physics] dlvo_cutoff = 0 with dlvo = true: need a cutoff gap > 0 m")
    if p.dlvo and p.min_separation <= 0:
        raise ConfigError("[physics] min_separation = 0 with dlvo = true: eq. 1 diverges at contact, "
                          "need a_c > 0 m")
    from taichi_dem.engine.forces import dlvo_force_np, dlvo_energy_np  # numpy twins, no Taichi needed

    h_on = 0.5 * h_cut
    rule = p.min_separation_rule
    F0 = -float(dlvo_force_np(0.0, vdw, edl, kappa, p.min_separation, h_on, h_cut, rule)) if p.dlvo else 0.0
    work = float(dlvo_energy_np(0.0, vdw, edl, kappa, p.min_separation, h_on, h_cut, rule)) if p.dlvo else 0.0
    delta0 = F0 / p.kn if p.kn > 0 else 0.0
    adhesion = -work + 0.5 * F0 * delta0  # energy to pull a pair apart from rest, J
    skin = n.skin * R
    r_cut = 2 * R + h_cut
    return Model(
        radius=R, mass=m, inertia=inertia, vdw=vdw, edl=edl, kappa=kappa, a_c=p.min_separation,
        min_separation_rule=rule, friction_bound=p.friction_bound,
        h_on=h_on, h_cut=h_cut, kn=p.kn, ks=p.ks, cn=p.cn, cs=p.cs, mu=p.friction,
        dlvo=p.dlvo, tangential=p.tangential, rotation=p.rotation, dt=dt, dt_limit=limit,
        dlvo_table=n.dlvo_table if p.dlvo else 0, r_cut=r_cut, r_list=r_cut + skin, skin=skin, max_overlap=n.max_overlap * R,
        pull_off=F0, adhesion_energy=adhesion if p.dlvo else 0.0,
    )
