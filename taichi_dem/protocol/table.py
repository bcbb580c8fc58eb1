"""The oedometer's load-step table: its columns (handed to the run-file writer) and the
``taichi-dem summary`` rendering of it (text table or one JSON object per load step)."""

from __future__ import annotations

import json
import math
from typing import Any

from taichi_dem.state import ControllerState

# column -> (dtype, units); "index" and "snapshot" are required by the run file (storage.schema)
LOAD_STEP_COLUMNS: dict[str, tuple[str, str]] = {
    "index": ("i8", "1 (load step number, 0-based)"),
    "p_ext": ("f8", "N/m"),
    "P_star": ("f8", "1 (p_ext * 2R / F0)"),
    "p": ("f8", "N/m"),
    "sxx": ("f8", "N/m (compressive positive)"),
    "sxy": ("f8", "N/m (compressive positive)"),
    "syy": ("f8", "N/m (compressive positive)"),
    "e": ("f8", "1 (void ratio (A_box - N pi R^2) / (N pi R^2), overlaps counted twice)"),
    "e_union": ("f8", "1 (void ratio with the union area of the discs, overlaps counted once)"),
    "z": ("f8", "1 (mean coordination, all discs)"),
    "z_without_rattlers": ("f8", "1"),
    "rattler_fraction": ("f8", "1"),
    "max_overlap_over_R": ("f8", "1"),
    "kinetic_energy": ("f8", "J"),
    "equilibrated": ("i8", "bool (0/1)"),
    "unbalanced_force_max": ("f8", "1 (max over non-rattler discs of |net force| / mean contact force)"),
    "unbalanced_force_mean": ("f8", "1 (mean over non-rattler discs of |net force| / mean contact force)"),
    "hold_dp": ("f8", "1 (hold test: |p_after - p_before| / p_ext; nan without hold test)"),
    "hold_dz": ("f8", "1 (hold test: z_after - z_before; nan without hold test)"),
    "hold_max_displacement": ("f8", "1 (hold test: largest disc displacement / R; nan without)"),
    "static": ("i8", "1 static by the hold test, 0 drifted beyond the loading.hold_*_tol, "
                     "-1 no hold test (loading.hold_steps = 0)"),
    "steps": ("i8", "1 (steps used in this load step)"),
    "wall_s": ("f8", "s"),
    "snapshot": ("i8", "1 (index of its snapshot)"),
    "mu": ("f8", "1"),
}

# the controller values every snapshot carries (the box strain rate is part of the State)
CONTROLLER_NAMES = list(ControllerState().as_dict())

SUMMARY_FIRST = ("index", "p_ext", "p", "P_star", "e", "e_union", "z", "z_without_rattlers",
                 "rattler_fraction", "equilibrated", "static", "steps", "wall_s")
_BOOL = ("equilibrated", "static")  # static: -1 (no hold test) is null in JSON, "-" in text


def _json_value(v: Any, integer: bool, boolean: bool) -> Any:
    if boolean:
        return None if int(v) < 0 else bool(v)
    if integer:
        return int(v)
    v = float(v)
    return v if math.isfinite(v) else None


def summary_columns(columns) -> list[str]:
    """Summary order: the headline columns first, then the rest in stored order."""
    first = [c for c in SUMMARY_FIRST if c in columns]
    return first + [c for c in columns if c not in first]


def summary_json(table: dict) -> list[str]:
    """One JSON object per load step (non-finite numbers as null, flags as booleans)."""
    cols = summary_columns(table)
    rows = len(table["index"]) if "index" in table else 0
    return [json.dumps({c: _json_value(table[c][r], table[c].dtype.kind in "iu", c in _BOOL)
                        for c in cols}) for r in range(rows)]


def summary_text(table: dict, header: str) -> str:
    """The load-step table as aligned text under ``header``."""
    cols = summary_columns(table)
    rows = len(table["index"]) if "index" in table else 0
    if rows == 0:
        return header + "\n(no load step recorded yet)\n"

    def fmt(c: str, v: Any) -> str:
        if c in _BOOL:
            return "-" if int(v) < 0 else ("yes" if v else "no")
        return str(int(v)) if table[c].dtype.kind in "iu" else f"{float(v):.4g}"

    cells = [[fmt(c, table[c][r]) for c in cols] for r in range(rows)]
    widths = [max(len(c), *(len(row[j]) for row in cells)) for j, c in enumerate(cols)]
    lines = [header, "  ".join(c.rjust(w) for c, w in zip(cols, widths))]
    lines += ["  ".join(v.rjust(w) for v, w in zip(row, widths)) for row in cells]
    return "\n".join(lines) + "\n"
