"""The typed state records every layer passes around (numpy, SI units, original disc order).

* :class:`State` — the dynamic state of the discs and the box: everything a restart needs
  (the static parameters are the :class:`~taichi_dem.engine.model.Model`, Warp's Model/State
  split). The Simulation returns it, the run file stores it, a resumed run loads it.
* :class:`Contacts` — the touching pairs of a state with their forces (derived, for analysis).
* :class:`ControllerState` — where the oedometer program stands (the box strain rate is part of
  :class:`State`).

Arrays are converted to float64 / int64 and their shapes checked on construction, so a record
that exists is well formed.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = ["State", "Contacts", "ControllerState"]


def _array(owner: str, name: str, value, dtype, shape: tuple) -> np.ndarray:
    """``value`` as a C-contiguous array of ``shape`` (-1 = any length) or ValueError."""
    arr = np.asarray(value)
    if arr.size == 0 and len(shape) > 1:
        arr = arr.reshape((0,) + tuple(shape[1:]))
    if arr.ndim != len(shape) or any(s != -1 and a != s for a, s in zip(arr.shape, shape)):
        want = "(" + ", ".join("M" if s == -1 else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{owner}.{name}: shape {arr.shape}, expected {want}")
    if np.dtype(dtype).kind == "i" and arr.size and arr.dtype.kind not in "iub":
        if not np.all(np.equal(np.mod(arr, 1), 0)):
            raise ValueError(f"{owner}.{name}: expected integer values, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=dtype)


@dataclass
class State:
    """Dynamic state of N discs in a periodic box that may change size.

    position (N, 2) m in [0, Lx) x [0, Ly); velocity (N, 2) m/s (peculiar: the affine box
    motion is not included); angular_velocity (N,) rad/s; box (2,) m; rate (2,) 1/s, the box
    strain rate dL/(L dt) per axis; step (global step count); time s; history_pairs (H, 2)
    original disc ids i < j and history_displacement (H, 2) m, the tangential spring stretch
    vector xi t of each contact that carries one (t = (-n_y, n_x), n the unit branch i -> j, as
    in :class:`Contacts`; the scalar xi does not depend on the order of the pair).
    """

    position: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    box: np.ndarray
    rate: np.ndarray
    step: int = 0
    time: float = 0.0
    history_pairs: np.ndarray | None = None
    history_displacement: np.ndarray | None = None

    def __post_init__(self) -> None:
        pos = np.asarray(self.position)
        if pos.ndim != 2 or pos.shape[1] != 2:
            raise ValueError(f"State.position: shape {pos.shape}, expected (N, 2)")
        n = pos.shape[0]
        self.position = _array("State", "position", pos, "f8", (n, 2))
        self.velocity = _array("State", "velocity", self.velocity, "f8", (n, 2))
        self.angular_velocity = _array("State", "angular_velocity", self.angular_velocity, "f8", (n,))
        self.box = _array("State", "box", self.box, "f8", (2,))
        self.rate = _array("State", "rate", self.rate, "f8", (2,))
        self.step, self.time = int(self.step), float(self.time)
        hp = np.zeros((0, 2)) if self.history_pairs is None else self.history_pairs
        self.history_pairs = _array("State", "history_pairs", hp, "i8", (-1, 2))
        h = self.history_pairs.shape[0]
        hd = np.zeros((0, 2)) if self.history_displacement is None else self.history_displacement
        self.history_displacement = _array("State", "history_displacement", hd, "f8", (h, 2))
        if h and (self.history_pairs.min() < 0 or self.history_pairs.max() >= n):
            raise ValueError(f"State.history_pairs: disc index out of range [0, {n})")

    @property
    def n(self) -> int:
        """Number of discs."""
        return int(self.position.shape[0])


@dataclass
class Contacts:
    """Touching pairs (gap h = r - 2R < 0) of a state, sorted by (i, j), original ids i < j.

    pairs (M, 2) int64; normal_force (M,) N, contact spring-dashpot plus DLVO along the line of
    centres, positive = repulsive; tangential_force (M,) N, the force on i along t = (-n_y, n_x)
    with n the unit branch i -> j; branch (M, 2) m, minimum-image x_j - x_i.
    """

    pairs: np.ndarray
    normal_force: np.ndarray
    tangential_force: np.ndarray
    branch: np.ndarray

    def __post_init__(self) -> None:
        self.pairs = _array("Contacts", "pairs", self.pairs, "i8", (-1, 2))
        m = self.pairs.shape[0]
        self.normal_force = _array("Contacts", "normal_force", self.normal_force, "f8", (m,))
        self.tangential_force = _array("Contacts", "tangential_force", self.tangential_force, "f8", (m,))
        self.branch = _array("Contacts", "branch", self.branch, "f8", (m, 2))
        if m and np.any(self.pairs[:, 0] >= self.pairs[:, 1]):
            raise ValueError("Contacts.pairs: expected i < j in every pair")

    def __len__(self) -> int:
        return int(self.pairs.shape[0])

    def coordination(self, n: int) -> np.ndarray:
        """Touching neighbours per disc (n,)."""
        return np.bincount(self.pairs.ravel(), minlength=n)


@dataclass
class ControllerState:
    """Position in the load program: load_step (0-based), steps_in_load (steps spent in it),
    calm (steps the equilibrium criteria have held), wall_s (wall time spent in it, s)."""

    load_step: int = 0
    steps_in_load: int = 0
    calm: int = 0
    wall_s: float = 0.0

    def __post_init__(self) -> None:
        self.load_step, self.steps_in_load = int(self.load_step), int(self.steps_in_load)
        self.calm, self.wall_s = int(self.calm), float(self.wall_s)

    def as_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}
