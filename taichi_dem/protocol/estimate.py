"""A-priori size of an oedometer program: steps and wall time, said in the run log before it starts."""

from __future__ import annotations

import math

from taichi_dem.config import Config
from taichi_dem.engine.model import build_model
from taichi_dem.protocol.program import pressure_program

# whole-program speed of the serial kernel measured on the 2-core development machine:
# 23 M particle-steps/s (N = 9000 paper cases) to 28 M (N = 900 study defaults)
RUN_SPEED = 2.5e7


def estimate_run(cfg: Config, particle_steps_per_s: float = 5e6) -> dict:
    """Rough a-priori size of the oedometer program of ``cfg``: steps, wall time and a message.

    Calibrated on the default program (N = 900, 1 CPU thread): the servo works at its rate cap
    I_max sqrt(p/m) most of the time, the compaction of the first load step needs a strain of
    ~1.7 ln(0.5 / phi_0) / 2 at the first pressure's cap and each later load step ~0.35 at its
    own cap; each load step also needs the ``window`` and ~10 contact relaxation times
    max(2 m_eff / c_n, c_n / k_n) (the latter dominates when overdamped, e.g. the sphere mass).
    Good to a factor ~2; ``particle_steps_per_s`` is the engine speed (``taichi-dem bench``).
    Returns {"steps", "seconds", "dt", "zeta", "message"}.
    """
    p = cfg.physics
    md = build_model(cfg, warn=lambda *a: None)
    m_eff = md.mass / 2
    zeta = p.cn / (2 * math.sqrt(m_eff * p.kn)) if p.kn > 0 else math.inf
    try:
        prog = pressure_program(cfg, md.pull_off)
    except ValueError:
        prog = []
    steps = 0.0
    if prog:
        cap0 = cfg.controller.max_inertial_number * math.sqrt(prog[0] / md.mass)
        strain = 1.7 * max(math.log(0.5 / cfg.system.packing_fraction), 0.0) / 2
        strain += 0.35 * sum(math.sqrt(prog[0] / pk) for pk in prog[1:])
        steps = strain / (cap0 * md.dt)
        tau = max(2 * m_eff / p.cn if p.cn > 0 else 0.0, p.cn / p.kn if p.kn > 0 else 0.0)
        steps += len(prog) * (cfg.loading.window + 10 * tau / md.dt)
    seconds = steps * cfg.system.n / particle_steps_per_s
    msg = (f"estimated run: ~{steps:.3g} steps of dt = {md.dt:.3g} s (stability limit "
           f"{md.dt_limit:.3g} s), ~{_duration(seconds)} at {particle_steps_per_s:.3g} "
           f"particle-steps/s for N = {cfg.system.n}")
    if zeta > 1:
        lam = math.ceil(zeta**2)
        msg += (f"; the contact is overdamped (damping ratio zeta = {zeta:.3g}): the step is "
                f"limited by 2 m_eff / c_n = {2 * m_eff / p.cn:.3g} s while the contact relaxes "
                f"in c_n / k_n = {p.cn / p.kn:.3g} s. Consider mass scaling: physics.mass_scaling "
                f"= {lam:.3g} brings zeta to ~1 (quasi-static results do not depend on the mass "
                "while the inertial number stays small)")
    return {"steps": steps, "seconds": seconds, "dt": md.dt, "zeta": zeta, "message": msg}


def _duration(s: float) -> str:
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    if s < 3 * 86400:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:.3g} days"
