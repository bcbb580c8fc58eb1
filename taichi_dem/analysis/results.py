"""The typed per-load-step cell result that the figures and the report read.

:class:`LoadStepCells` holds, for one load step's equilibrated snapshot, the load-step row it
belongs to, the per-cell arrays of :class:`~taichi_dem.analysis.cells.CellResult` and the vertex
ellipses of :func:`~taichi_dem.analysis.shape.cell_ellipses`, the graph scalars of
:meth:`CellResult.summary` and the statistics of
:func:`~taichi_dem.analysis.stats.cell_statistics`. It is built in two places only:
:meth:`LoadStepCells.from_cells` (the analysis, :mod:`taichi_dem.analysis.run_cells`) and
:func:`read_cells` (the companion file ``RUN.cells.h5`` via
:func:`taichi_dem.storage.cellfile.load_cells`), and it gives the file its content with
:meth:`LoadStepCells.scalars` / :meth:`LoadStepCells.arrays` and ``cells --json`` its lines with
:meth:`LoadStepCells.as_json`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields

import numpy as np

from taichi_dem.analysis.cells import CellResult
from taichi_dem.analysis.shape import cell_ellipses
from taichi_dem.analysis.stats import ESTIMATORS, cell_statistics
from taichi_dem.analysis.tailfit import TailFit
from taichi_dem.storage.cellfile import cells_path, load_cells

__all__ = ["LoadStepCells", "read_cells", "ROW_COLUMNS", "ARRAY_FIELDS", "BIN_FIELDS"]

# the float columns of the run file's load-step table kept with the cells (besides the step's
# index, as load_step, and its snapshot)
ROW_COLUMNS = ("p_ext", "P_star", "p", "e", "mu")
ARRAY_FIELDS = ("order", "area", "area_over_vg", "aspect_ratio", "orientation", "centroid",
                "encloses_floating", "members", "member_offsets", "ellipse_aspect_ratio",
                "ellipse_orientation")
# ba_by_order in the file: one (K,) dataset per entry of an order class, "ba_" + entry name
_BIN_ENTRIES = ("lo", "hi", "count") + tuple(x for e in ESTIMATORS for x in (e, f"{e}_sem"))
BIN_FIELDS = tuple(f"ba_{e}" for e in _BIN_ENTRIES)
_TAIL_FIELDS = tuple(f.name for f in fields(TailFit))
_TAILS = (("tail", "tail_"), ("tail_bond", "tail_bond_"))  # (field, file prefix)
_DICTS = ("ba_by_order", "tail", "tail_bond")


def _label(lo: int, hi: int) -> str:
    return str(lo) if lo == hi else (f">={lo}" if hi < 0 else f"{lo}-{hi}")


def _finite_or_none(v):
    if isinstance(v, dict):
        return {k: _finite_or_none(x) for k, x in v.items()}
    return None if isinstance(v, float) and not math.isfinite(v) else v


@dataclass(frozen=True, eq=False)
class LoadStepCells:
    """Cells of one load step (F_c cells).

    Load-step row: load_step (0-based index), snapshot (its snapshot in the run file), p_ext and
    p (N/m, target and measured pressure), P_star (p_ext 2R / F0), e (void ratio), mu (friction).

    Per cell, as in :class:`~taichi_dem.analysis.cells.CellResult`: order (F_c,) int, area (F_c,)
    m^2, area_over_vg (F_c,) = v_c / (pi R^2), aspect_ratio (F_c,) b/a of the area second-moment
    tensor, orientation (F_c,) rad, centroid (F_c, 2) m, encloses_floating (F_c,) bool, members
    (sum c,) disc ids, member_offsets (F_c + 1,); and of the vertex ellipse
    (:mod:`~taichi_dem.analysis.shape`): ellipse_aspect_ratio (F_c,) b/a, ellipse_orientation
    (F_c,) rad.

    Graph scalars (:meth:`CellResult.summary`): n_discs, n_cells, V, E, F, z (pruned graph),
    z_all (all discs), rattler_fraction, c_mean, euler = V - E + F, area_residual (m^2),
    area_residual_rel, non_disc_faces and its parts non_disc_* (see ``cells``).

    Statistics (:func:`~taichi_dem.analysis.stats.cell_statistics`, cells enclosing a floating
    cluster excluded): aspect_ratio_mean, aspect_ratio_mean_c5 (area tensor; all cells, c >= 5),
    ellipse_aspect_ratio_mean, ellipse_aspect_ratio_mean_c5 (vertex ellipse), v_over_vg_mean,
    bond_length_mean (m); ba_by_order {order class: {lo, hi, count, area_tensor,
    area_tensor_sem, vertex_ellipse, vertex_ellipse_sem}}; tail and tail_bond, the
    :class:`~taichi_dem.analysis.tailfit.TailFit` fields of v_c / v_g and of the volumes over
    the mean bond disc (stored flat as ``tail_<field>`` and ``tail_bond_<field>``).
    """

    load_step: int
    snapshot: int
    p_ext: float
    P_star: float
    p: float
    e: float
    mu: float
    order: np.ndarray
    area: np.ndarray
    area_over_vg: np.ndarray
    aspect_ratio: np.ndarray
    orientation: np.ndarray
    centroid: np.ndarray
    encloses_floating: np.ndarray
    members: np.ndarray
    member_offsets: np.ndarray
    ellipse_aspect_ratio: np.ndarray
    ellipse_orientation: np.ndarray
    n_discs: int
    n_cells: int
    V: int
    E: int
    F: int
    z: float
    z_all: float
    rattler_fraction: float
    c_mean: float
    euler: int
    area_residual: float
    area_residual_rel: float
    non_disc_faces: int
    non_disc_wrapping: int
    non_disc_outer: int
    non_disc_floating_faces: int
    non_disc_floating_components: int
    non_disc_floating_discs: int
    non_disc_enclosing: int
    aspect_ratio_mean: float
    aspect_ratio_mean_c5: float
    ellipse_aspect_ratio_mean: float
    ellipse_aspect_ratio_mean_c5: float
    v_over_vg_mean: float
    bond_length_mean: float
    ba_by_order: dict
    tail: dict
    tail_bond: dict

    @classmethod
    def from_cells(cls, row: dict, result: CellResult, position, box, branch) -> LoadStepCells:
        """The record of a load step: ``row`` {load_step, snapshot, ROW_COLUMNS: value}, the
        cells ``result`` of its snapshot (found with ``radius``) and the snapshot's positions
        (N, 2) m, box (2,) m and contact branch vectors (M, 2) m."""
        ell = cell_ellipses(position, box, result.members, result.member_offsets)
        stats = cell_statistics(result, ell.aspect_ratio, branch)
        arrays = {k: getattr(result, k) for k in ARRAY_FIELDS if not k.startswith("ellipse_")}
        return cls(**row, **arrays, ellipse_aspect_ratio=ell.aspect_ratio,
                   ellipse_orientation=ell.orientation, **result.summary(), **stats)

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-cell arrays {ARRAY_FIELDS: array} and ba_by_order as {BIN_FIELDS: (K,) array}."""
        out = {k: getattr(self, k) for k in ARRAY_FIELDS}
        rows = list(self.ba_by_order.values())
        for entry, name in zip(_BIN_ENTRIES, BIN_FIELDS):
            dtype = np.int64 if entry in ("lo", "hi", "count") else np.float64
            out[name] = np.array([r[entry] for r in rows], dtype=dtype)
        return out

    def scalars(self) -> dict:
        """Every scalar, flat (the tail fits as ``tail_<field>``, ``tail_bond_<field>``): the
        attributes of the file's step."""
        out = {f.name: getattr(self, f.name) for f in fields(self)
               if f.name not in ARRAY_FIELDS and f.name not in _DICTS}
        for name, prefix in _TAILS:
            out.update({prefix + k: v for k, v in getattr(self, name).items()})
        return out

    def as_json(self) -> dict:
        """One ``cells --json`` object: :meth:`scalars` and ``ba_by_order`` (non-finite -> None)."""
        return _finite_or_none({**self.scalars(), "ba_by_order": self.ba_by_order})

    @classmethod
    def from_stored(cls, d: dict, where: str) -> LoadStepCells:
        """The record from one :func:`~taichi_dem.storage.cellfile.load_cells` dict; ValueError
        naming ``where`` and the keys when they are not exactly this record's."""
        rest = dict(d)
        tails = {}
        for name, prefix in reversed(_TAILS):  # "tail_bond_" before its prefix "tail_"
            tails[name] = {k[len(prefix):]: rest.pop(k) for k in list(rest) if k.startswith(prefix)}
        names = [f.name for f in fields(cls) if f.name not in _DICTS] + list(BIN_FIELDS)
        missing = [k for k in names if k not in rest]
        missing += [f"{p}{k}" for name, p in _TAILS for k in _TAIL_FIELDS if k not in tails[name]]
        extra = sorted(k for k in rest if k not in names)
        extra += sorted(f"{p}{k}" for name, p in _TAILS for k in tails[name] if k not in _TAIL_FIELDS)
        if missing or extra:
            raise ValueError(f"{where}: missing {missing}, unexpected {extra}; rewrite the file "
                             "with `taichi-dem cells RUN.h5`")
        bins = {}
        for k in range(len(rest["ba_lo"])):
            entry = {e: rest[f"ba_{e}"][k].item() for e in _BIN_ENTRIES}
            bins[_label(entry["lo"], entry["hi"])] = entry
        return cls(**{k: rest[k] for k in names if k not in BIN_FIELDS}, ba_by_order=bins, **tails)


def read_cells(run_path: str | os.PathLike) -> list[LoadStepCells]:
    """The :class:`LoadStepCells` of every analysed load step from ``RUN.cells.h5``.

    Raises :class:`~taichi_dem.storage.cellfile.MissingDataError` when the file is missing,
    ValueError when its content is not this record's.
    """
    path = cells_path(run_path)
    return [LoadStepCells.from_stored(d, f"{path} step {k}") for k, d in enumerate(load_cells(run_path))]
