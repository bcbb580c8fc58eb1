"""A-priori size of an oedometer program: steps and wall time, said in the run log before it starts."""

from __future__ import annotations

import math

from taichi_dem.config import Config
from taichi_dem.engine import cost
from taichi_dem.engine.model import build_model
from taichi_dem.protocol.program import pressure_program

def load_step_steps(cfg: Config, md=None) -> list[float]:
    """Estimated steps each load step of ``cfg``'s program needs to equilibrate (see
    :func:`estimate_run`; not capped at ``loading.max_steps``)."""
    p = cfg.physics
    md = md or build_model(cfg, warn=lambda *a: None)
    try:
        prog = pressure_program(cfg, md.pull_off)
    except ValueError:
        return []
    m_eff = md.mass / 2
    cap0 = cfg.controller.max_inertial_number * math.sqrt(prog[0] / md.mass)
    tau = max(2 * m_eff / p.cn if p.cn > 0 else 0.0, p.cn / p.kn if p.kn > 0 else 0.0)
    settle = cfg.loading.window + 10 * tau / md.dt
    strains = [1.7 * max(math.log(0.5 / cfg.system.packing_fraction), 0.0) / 2]
    strains += [0.35 * math.sqrt(prog[0] / pk) for pk in prog[1:]]
    return [s / (cap0 * md.dt) + settle for s in strains]


def estimate_run(cfg: Config, particle_steps_per_s: float | None = None,
                 cost_model: cost.CostModel | None = None) -> dict:
    """Rough a-priori size of the oedometer program of ``cfg``: steps, wall time and a message.

    Steps (calibrated on the default program, N = 900): the servo works at its rate cap
    I_max sqrt(p/m) most of the time, the compaction of the first load step needs a strain of
    ~1.7 ln(0.5 / phi_0) / 2 at the first pressure's cap and each later load step ~0.35 at its
    own cap; each load step also needs the ``window`` and ~10 contact relaxation times
    max(2 m_eff / c_n, c_n / k_n) (the latter dominates when overdamped, e.g. the sphere mass).
    Good to a factor ~2. The run does at most ``loading.max_steps`` per load step: ``steps`` and
    ``seconds`` are what it will do, ``steps_needed`` and ``seconds_needed`` what equilibrating
    every load step would take.

    Wall time of the stepping (frames, snapshots and the cells at the end not included): at
    ``particle_steps_per_s`` if given, else from the measured step cost
    (:mod:`taichi_dem.engine.cost`; ``cost_model`` or :func:`cost.load`) of the kernel and thread
    count ``cfg`` runs with, with the listed pairs of a loose packing in the first load step and
    of a dense one in the others. NaN where no cost was measured (another arch).

    Returns {"steps", "seconds", "steps_needed", "seconds_needed", "over_budget" (load steps
    that need more than max_steps), "dt", "zeta", "kernel", "threads", "message"}.
    """
    p = cfg.physics
    md = build_model(cfg, warn=lambda *a: None)
    n = cfg.system.n
    m_eff = md.mass / 2
    zeta = p.cn / (2 * math.sqrt(m_eff * p.kn)) if p.kn > 0 else math.inf
    needed = load_step_steps(cfg, md)
    budget = cfg.loading.max_steps
    done = [min(s, budget) for s in needed]
    model = cost_model or cost.load()
    kernel, threads = cost.step_kernel(cfg.backend, n, model), cfg.backend.threads
    where = f"{kernel} kernel, {threads} CPU thread{'s' if threads > 1 else ''}"
    if particle_steps_per_s is not None:
        def wall(steps):
            return sum(steps) * n / particle_steps_per_s
        how = f"at {particle_steps_per_s:.3g} particle-steps/s"
    else:
        found = model.step_cost(kernel, threads) if cfg.backend.arch == "cpu" else None
        if found is None:
            def wall(steps):
                return math.nan
            how = f"(no step cost measured for arch = {cfg.backend.arch!r}, {where})"
        else:
            step_cost, measured = found
            pairs = [cost.PAIRS_PER_DISC["loose"] * n] + [cost.PAIRS_PER_DISC["dense"] * n] * (len(needed) - 1)

            def wall(steps):
                return sum(s * step_cost.seconds(n, pp) for s, pp in zip(steps, pairs))
            rate = sum(done) * n / wall(done) if wall(done) > 0 else math.nan
            how = (f"at ~{rate:.3g} particle-steps/s ({where}; step cost of {measured} "
                   f"thread{'s' if measured > 1 else ''} "
                   f"measured on {model.measured_on})")
    seconds, seconds_needed = wall(done), wall(needed)
    over = sum(s > budget for s in needed)
    msg = (f"estimated run: ~{sum(done):.3g} steps of dt = {md.dt:.3g} s (stability limit "
           f"{md.dt_limit:.3g} s), ~{_duration(seconds)} of stepping {how} for N = {n}")
    if over:
        msg += (f"; {over} of the {len(needed)} load steps need more than loading.max_steps = "
                f"{budget} steps and will be recorded as NOT equilibrated (equilibrating all "
                f"would take ~{sum(needed):.3g} steps, ~{_duration(seconds_needed)})")
    if zeta > 1:
        lam = math.ceil(zeta**2)
        msg += (f"; the contact is overdamped (damping ratio zeta = {zeta:.3g}): the step is "
                f"limited by 2 m_eff / c_n = {2 * m_eff / p.cn:.3g} s while the contact relaxes "
                f"in c_n / k_n = {p.cn / p.kn:.3g} s. Consider mass scaling: physics.mass_scaling "
                f"= {lam:.3g} brings zeta to ~1 (quasi-static results do not depend on the mass "
                "while the inertial number stays small)")
    return {"steps": sum(done), "seconds": seconds, "steps_needed": sum(needed),
            "seconds_needed": seconds_needed, "over_budget": over, "dt": md.dt, "zeta": zeta,
            "kernel": kernel, "threads": threads, "message": msg}


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "an unknown time"
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    if s < 3 * 86400:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:.3g} days"
