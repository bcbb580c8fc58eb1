"""Is an equilibrated load step static? The measurements of docs/physics.md §4 ("Static
equilibrium, verified") that the oedometer records with every load step.

* :func:`balance_columns`: the unbalanced-force ratios of the load-step snapshot
  (:func:`taichi_dem.analysis.balance.unbalanced_force`): max and mean over the non-rattler discs
  of |sum F_i| / <|f_c|>, with the per-disc net force of the Simulation
  (:meth:`Simulation.disc_forces`, forces re-evaluated at the snapshot) and the contact forces
  sqrt(f_n^2 + f_t^2) of the snapshot.
* :func:`hold_test`: from the snapshot, servo off and box fixed (strain rate 0), run
  ``loading.hold_steps`` steps and compare: hold_dp = |p_after - p_before| / p_ext,
  hold_dz = z_after - z_before (mean coordination of all discs), hold_max_displacement = the
  largest disc displacement over the hold (minimum image) / R. ``static`` = 1 when all three are
  within the ``loading.hold_*_tol`` tolerances, else 0; without a hold test (hold_steps = 0) the
  three are nan and ``static`` = -1.

The hold moves the Simulation on; the caller reloads the snapshot afterwards, so the recorded
trajectory does not depend on whether, or how long, the hold test ran.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from taichi_dem.analysis.balance import unbalanced_force
from taichi_dem.geometry import minimum_image
from taichi_dem.storage.snapshot import Snapshot

NOT_TESTED = -1  # ``static`` when loading.hold_steps = 0


@dataclass(frozen=True)
class HoldCriteria:
    """steps: hold length (0 = no hold test); pressure_tol: allowed |p_after - p_before| / p_ext;
    z_tol: allowed |z_after - z_before|; displacement_tol: allowed largest displacement / R."""

    steps: int
    pressure_tol: float
    z_tol: float
    displacement_tol: float

    @classmethod
    def from_config(cls, loading) -> HoldCriteria:
        return cls(steps=loading.hold_steps, pressure_tol=loading.hold_pressure_tol,
                   z_tol=loading.hold_z_tol, displacement_tol=loading.hold_displacement_tol)


def balance_columns(sim, snap: Snapshot) -> dict[str, float]:
    """unbalanced_force_max and _mean (dimensionless) of ``snap``, which ``sim`` holds."""
    c = snap.contacts
    fb = unbalanced_force(sim.disc_forces(), c.pairs, np.hypot(c.normal_force, c.tangential_force))
    return {"unbalanced_force_max": fb.max, "unbalanced_force_mean": fb.mean}


def hold_test(sim, snap: Snapshot, p_before: float, p_ext: float, criteria: HoldCriteria) -> dict:
    """Hold-test columns (module docstring) of ``snap``, which ``sim`` holds; p_before is its
    pressure (N/m), p_ext the load step's external pressure (N/m). Leaves the servo off and
    ``sim`` advanced by ``criteria.steps`` steps (the caller reloads ``snap``)."""
    if criteria.steps == 0:
        nan = math.nan
        return {"hold_dp": nan, "hold_dz": nan, "hold_max_displacement": nan, "static": NOT_TESTED}
    n, box = sim.n, snap.state.box
    sim.set_servo(None)
    sim.set_rate((0.0, 0.0))
    sim.run(criteria.steps)
    after = sim.state(history=False)
    dp = abs(sim.pressure() - p_before) / p_ext
    dz = 2.0 * len(sim.contacts().pairs) / n - 2.0 * len(snap.contacts.pairs) / n
    moved = minimum_image(after.position - snap.state.position, box)
    disp = float(np.sqrt(np.max(np.einsum("ij,ij->i", moved, moved)))) / sim.model.radius
    static = (dp <= criteria.pressure_tol and abs(dz) <= criteria.z_tol
              and disp <= criteria.displacement_tol)
    return {"hold_dp": dp, "hold_dz": dz, "hold_max_displacement": disp, "static": int(static)}


def describe(row: dict, criteria: HoldCriteria) -> str:
    """The log's words for a row's static check."""
    ub = f"unbalanced force max {row['unbalanced_force_max']:.3g}, mean {row['unbalanced_force_mean']:.3g}"
    if row["static"] == NOT_TESTED:
        return f"{ub}; no hold test (loading.hold_steps = 0)"
    verdict = "static" if row["static"] == 1 else "NOT static (recorded as static = 0)"
    return (f"{ub}; hold test over {criteria.steps} steps: {verdict}: |dp|/p_ext "
            f"{row['hold_dp']:.2e} (tol {criteria.pressure_tol:g}), dz {row['hold_dz']:+.4f} (tol "
            f"{criteria.z_tol:g}), max displacement {row['hold_max_displacement']:.3g} R (tol "
            f"{criteria.displacement_tol:g})")
