"""The Snapshot record: one frame of a run file — a :class:`~taichi_dem.state.State`, its
:class:`~taichi_dem.state.Contacts`, the controller values the writer's caller keeps with it,
the frame kind and its load step."""

from __future__ import annotations

from dataclasses import dataclass, field

from taichi_dem.state import Contacts, State
from taichi_dem.storage.schema import KINDS


@dataclass
class Snapshot:
    """state: the full dynamic state (restart point); contacts: its touching pairs and forces;
    kind: "periodic" or "load_step"; load_step: the load step it belongs to (-1 for none);
    controller: name -> value (floats), the names fixed when the run file was created."""

    state: State
    contacts: Contacts
    kind: str = "periodic"
    load_step: int = -1
    controller: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.state, State):
            raise TypeError(f"Snapshot.state: expected a State, got {type(self.state).__name__}")
        if not isinstance(self.contacts, Contacts):
            raise TypeError(f"Snapshot.contacts: expected Contacts, got {type(self.contacts).__name__}")
        if self.kind not in KINDS:
            raise ValueError(f"Snapshot.kind: {self.kind!r}, expected one of {KINDS}")
        self.load_step = int(self.load_step)
        n = self.state.n
        pairs = self.contacts.pairs
        if pairs.size and (pairs.min() < 0 or pairs.max() >= n):
            raise ValueError(f"Snapshot.contacts.pairs: disc index out of range [0, {n})")
        self.controller = {str(k): float(v) for k, v in dict(self.controller).items()}

    @property
    def step(self) -> int:
        return self.state.step

    @property
    def n_particles(self) -> int:
        return self.state.n

    @property
    def n_contacts(self) -> int:
        return len(self.contacts)
