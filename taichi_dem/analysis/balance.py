"""Static equilibrium of a packing: the unbalanced-force ratio (dimensionless).

    max_i |F_i| / <|f_c|>   and   mean_i |F_i| / <|f_c|>

with F_i (N) the total force on disc i (contacts, DLVO and any other interaction: the
Simulation's per-disc force), taken over the non-rattler discs, and <|f_c|> (N) the mean over
all contacts of the contact force magnitude sqrt(f_n^2 + f_t^2). A packing in static equilibrium
has ratios ~ 0 (the DEM convention is ~1e-3 or below); random forces give O(1).

Rattlers: discs left with fewer than two contacts after removing such discs repeatedly
(``analysis.cells.prune``, the same pruning as the cells). They carry no load path and may move
freely, so their residual force says nothing about the network's equilibrium.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from taichi_dem.analysis.cells import as_pairs, prune

__all__ = ["ForceBalance", "unbalanced_force"]


@dataclass(frozen=True)
class ForceBalance:
    """max, mean: max_i and mean_i of |F_i| / <|f_c|> over the discs considered (dimensionless,
    nan when none is considered or <|f_c|> = 0); n_discs: number of discs considered;
    mean_contact_force: <|f_c|> in N (nan without contacts)."""

    max: float
    mean: float
    n_discs: int
    mean_contact_force: float


def _check(disc_force, pairs, magnitude):
    f = np.asarray(disc_force, dtype=np.float64)
    if f.ndim != 2 or f.shape[1] != 2 or not np.all(np.isfinite(f)):
        raise ValueError(f"disc_force: shape {f.shape}; expected (N, 2) finite forces in N")
    key = as_pairs(pairs, f.shape[0])
    m = np.asarray(magnitude, dtype=np.float64)
    if m.shape != (key.shape[0],) or not np.all(np.isfinite(m) & (m >= 0)):
        raise ValueError(f"contact_force_magnitude: shape {m.shape}; expected ({key.shape[0]},) finite "
                         "values >= 0 in N, one per pair")
    return f, key, m


def unbalanced_force(disc_force, pairs, contact_force_magnitude, exclude_rattlers: bool = True) -> ForceBalance:
    """Unbalanced-force ratio of a packing (module docstring).

    disc_force: (N, 2) total force on each disc, N. pairs: (M, 2) integer ids of the touching
    pairs, each once. contact_force_magnitude: (M,) sqrt(f_n^2 + f_t^2) of each contact, N.
    exclude_rattlers: consider only discs with >= 2 contacts after repeated pruning (default);
    False considers every disc. Raises ValueError for malformed input.
    """
    f, p, mag = _check(disc_force, pairs, contact_force_magnitude)
    n = f.shape[0]
    if exclude_rattlers:
        considered = np.zeros(n, dtype=bool)
        considered[p[prune(p, n)].ravel()] = True
    else:
        considered = np.ones(n, dtype=bool)
    scale = float(mag.mean()) if mag.size else float("nan")
    net = np.hypot(f[considered, 0], f[considered, 1])
    if net.size == 0 or not scale > 0:
        return ForceBalance(max=float("nan"), mean=float("nan"), n_discs=int(net.size), mean_contact_force=scale)
    return ForceBalance(max=float(net.max() / scale), mean=float(net.mean() / scale),
                        n_discs=int(net.size), mean_contact_force=scale)
