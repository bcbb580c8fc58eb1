"""The load program of the oedometer test: the external pressures of its load steps."""

from __future__ import annotations


def pressure_program(cfg, pull_off: float) -> list[float]:
    """External pressures (N/m) of the load steps: [loading] pressure, or P_star * F0 / (2R)
    with the DLVO pull-off force F0 (N) and the disc radius R (m)."""
    ld = cfg.loading
    if ld.pressure:
        return list(ld.pressure)
    if pull_off <= 0:
        raise ValueError("[loading] P_star needs the DLVO pull-off force F0 > 0 (physics.dlvo = "
                         "true); for a cohesionless scene give [loading] pressure in N/m")
    return [p * pull_off / (2 * cfg.physics.radius) for p in ld.P_star]
