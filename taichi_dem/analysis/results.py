"""The typed per-load-step cell result that the figures and the report read.

:class:`LoadStepCells` holds, for one load step's equilibrated snapshot, the load-step row it
belongs to, the per-cell arrays of :class:`~taichi_dem.analysis.cells.CellResult`, the graph
scalars of :meth:`CellResult.summary` and the statistics of
:func:`~taichi_dem.analysis.stats.cell_statistics`. It is built in two places only:
:meth:`LoadStepCells.from_cells` (the analysis, :mod:`taichi_dem.analysis.run_cells`) and
:func:`read_cells` (the companion file ``RUN.cells.h5`` via
:func:`taichi_dem.storage.cellfile.load_cells`), and it gives the file its content with
:meth:`LoadStepCells.scalars` / :meth:`LoadStepCells.arrays`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, fields

import numpy as np

from taichi_dem.analysis.cells import CellResult
from taichi_dem.analysis.stats import cell_statistics
from taichi_dem.storage.cellfile import cells_path, load_cells

__all__ = ["LoadStepCells", "read_cells", "ROW_COLUMNS", "ARRAY_FIELDS"]

# the float columns of the run file's load-step table kept with the cells (besides the step's
# index, as load_step, and its snapshot)
ROW_COLUMNS = ("p_ext", "P_star", "p", "e", "mu")
ARRAY_FIELDS = ("order", "area", "area_over_vg", "aspect_ratio", "orientation", "centroid",
                "encloses_floating", "members", "member_offsets")
_FIT = "fit_"


@dataclass(frozen=True, eq=False)
class LoadStepCells:
    """Cells of one load step (F_c cells).

    Load-step row: load_step (0-based index), snapshot (its snapshot in the run file), p_ext and
    p (N/m, target and measured pressure), P_star (p_ext 2R / F0), e (void ratio), mu (friction).

    Per cell, as in :class:`~taichi_dem.analysis.cells.CellResult`: order (F_c,) int, area (F_c,)
    m^2, area_over_vg (F_c,) = v_c / (pi R^2), aspect_ratio (F_c,) b/a, orientation (F_c,) rad,
    centroid (F_c, 2) m, encloses_floating (F_c,) bool, members (sum c,) disc ids,
    member_offsets (F_c + 1,).

    Graph scalars (:meth:`CellResult.summary`): n_discs, n_cells, V, E, F, z (pruned graph),
    z_all (all discs), rattler_fraction, c_mean, euler = V - E + F, area_residual (m^2),
    area_residual_rel, non_disc_faces and its parts non_disc_* (see ``cells``).

    Statistics (:func:`~taichi_dem.analysis.stats.cell_statistics`, cells enclosing a floating
    cluster excluded): aspect_ratio_mean, aspect_ratio_mean_c5 (cells with c >= 5),
    v_over_vg_mean and ``fit``, the tail fit of P(v_c/v_g) (:func:`stats.fit_tail` keys: alpha,
    alpha_err, xmin, ks_powerlaw, n_tail, n, lam, ks_exponential, llr, llr_normalized, p_value,
    preferred), stored in the file as ``fit_<key>``.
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
    v_over_vg_mean: float
    fit: dict

    @classmethod
    def from_cells(cls, row: dict, result: CellResult) -> LoadStepCells:
        """The record of a load step: ``row`` {load_step, snapshot, ROW_COLUMNS: value} and the
        cells ``result`` of its snapshot (found with ``radius``)."""
        stats = cell_statistics(result)
        fit = {k[len(_FIT):]: v for k, v in stats.items() if k.startswith(_FIT)}
        rest = {k: v for k, v in stats.items() if not k.startswith(_FIT)}
        return cls(**row, **{k: getattr(result, k) for k in ARRAY_FIELDS}, **result.summary(),
                   **rest, fit=fit)

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-cell arrays {ARRAY_FIELDS: array}."""
        return {k: getattr(self, k) for k in ARRAY_FIELDS}

    def scalars(self) -> dict:
        """Every scalar, flat (the fit as ``fit_<key>``): the attributes of the file's step."""
        out = {f.name: getattr(self, f.name) for f in fields(self)
               if f.name not in ARRAY_FIELDS and f.name != "fit"}
        out.update({_FIT + k: v for k, v in self.fit.items()})
        return out

    @classmethod
    def from_stored(cls, d: dict, where: str) -> LoadStepCells:
        """The record from one :func:`~taichi_dem.storage.cellfile.load_cells` dict; ValueError
        naming ``where`` and the keys when they are not exactly this record's."""
        fit = {k[len(_FIT):]: v for k, v in d.items() if k.startswith(_FIT)}
        names = [f.name for f in fields(cls) if f.name != "fit"]
        missing = [k for k in names if k not in d]
        extra = sorted(k for k in d if k not in names and not k.startswith(_FIT))
        if missing or extra or not fit:
            raise ValueError(f"{where}: missing {missing + ([] if fit else ['fit_*'])}, unexpected "
                             f"{extra}; rewrite the file with `taichi-dem cells RUN.h5`")
        return cls(**{k: d[k] for k in names}, fit=fit)


def read_cells(run_path: str | os.PathLike) -> list[LoadStepCells]:
    """The :class:`LoadStepCells` of every analysed load step from ``RUN.cells.h5``.

    Raises :class:`~taichi_dem.storage.cellfile.MissingDataError` when the file is missing,
    ValueError when its content is not this record's.
    """
    path = cells_path(run_path)
    return [LoadStepCells.from_stored(d, f"{path} step {k}") for k, d in enumerate(load_cells(run_path))]
