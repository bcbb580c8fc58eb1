"""Reading a run file, also while its run is still writing it (SWMR read, refreshed)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from taichi_dem.state import Contacts, State
from taichi_dem.storage import attrs, hdf5
from taichi_dem.storage.schema import (HISTORY_ATTR, KINDS, ROW_LAST, ROW_SNAPSHOT, RunFileError,
                                       check_schema, column_names, consistent_lengths, py)
from taichi_dem.storage.snapshot import Snapshot


class RunReader(hdf5.Handle):
    """A run file opened for reading: metadata as attributes, frames and load steps on demand.

    ``config`` (nested dict), ``config_toml`` (the config text the run goes on with),
    ``config_history`` (the configs it was resumed from before a change, oldest first: dicts
    {config_toml, config, load_steps, snapshots, replaced}, see ``storage.writer``), ``version``,
    ``n_particles``, ``controller_names``, ``columns`` (load-step column -> units).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._f = hdf5.open_read(self.path)
        try:
            check_schema(self._f, self.path)
            a = self._f.attrs
            self.version: int = int(py(a["version"]))
            self.config_toml: str = str(py(a.get("config_toml", "")))
            self.taichi_dem_version: str = str(py(a.get("taichi_dem_version", "")))
            self.units: str = str(py(a.get("units", "")))
            self.config: dict = attrs.read_config(self._f["config"].attrs)
            self.config_history: list[dict] = json.loads(py(a.get(HISTORY_ATTR, "[]")))
            self.n_particles: int = int(py(a["n_particles"]))
            self.controller_names: list[str] = [str(x) for x in py(
                self._f["snapshots/controller"].attrs.get("names", np.array([], dtype=object)))]
            self.columns: dict[str, str] = {
                c: str(py(self._f["load_steps"][c].attrs.get("units", "")))
                for c in column_names(self._f)}
        except KeyError as exc:
            self._f.close()
            raise RunFileError(f"{self.path}: incomplete run file, missing {exc}") from None
        except BaseException:
            self._f.close()
            raise

    @property
    def radius(self) -> float:
        """Disc radius R (m), from the stored config."""
        try:
            return float(self.config["physics"]["radius"])
        except KeyError:
            raise RunFileError(f"{self.path}: config has no physics.radius") from None

    def _lengths(self) -> dict[str, int]:
        return consistent_lengths(self._f, refresh=True)

    @property
    def n_snapshots(self) -> int:
        return self._lengths()["snapshots/step"]

    @property
    def n_load_steps(self) -> int:
        return self._lengths().get(f"load_steps/{ROW_LAST}", 0)

    def load_steps(self) -> dict[str, np.ndarray]:
        """The load-step table: column -> (S,) array, complete rows only, stored order."""
        ns = self.n_load_steps
        return {c: self._f["load_steps"][c][:ns] for c in self.columns}

    def frames(self) -> dict[str, np.ndarray]:
        """Per-frame scalars of the complete frames: step, time, load_step, kind (str array)."""
        nf = self.n_snapshots
        s = self._f["snapshots"]
        out = {n: s[n][:nf] for n in ("step", "time", "load_step")}
        out["kind"] = np.array(KINDS, dtype=object)[s["kind"][:nf].astype(np.int64)]
        return out

    def snapshot(self, k: int) -> Snapshot:
        """Frame k (negative k counts from the end)."""
        nf = self.n_snapshots
        k = int(k)
        if not -nf <= k < nf:
            raise IndexError(f"snapshot {k} out of range: {self.path} has {nf} complete snapshots")
        k %= nf
        s = self._f["snapshots"]
        c0, cn = int(s["contact_start"][k]), int(s["contact_count"][k])
        h0, hn = int(s["history_start"][k]), int(s["history_count"][k])
        ctrl = s["controller"][k]
        state = State(position=s["position"][k], velocity=s["velocity"][k],
                      angular_velocity=s["angular_velocity"][k], box=s["box"][k],
                      rate=s["rate"][k], step=int(s["step"][k]), time=float(s["time"][k]),
                      history_pairs=s["history_pairs"][h0:h0 + hn],
                      history_displacement=s["history_displacement"][h0:h0 + hn])
        contacts = Contacts(pairs=s["contact_pairs"][c0:c0 + cn],
                            normal_force=s["contact_normal_force"][c0:c0 + cn],
                            tangential_force=s["contact_tangential_force"][c0:c0 + cn],
                            branch=s["contact_branch"][c0:c0 + cn])
        return Snapshot(state=state, contacts=contacts, kind=KINDS[int(s["kind"][k])],
                        load_step=int(s["load_step"][k]),
                        controller={n: float(ctrl[i]) for i, n in enumerate(self.controller_names)})

    def last_snapshot(self) -> Snapshot | None:
        """The last complete snapshot (for resume), or None if there is none."""
        return self.snapshot(-1) if self.n_snapshots else None

    def load_step_snapshot(self, i: int) -> Snapshot:
        """The snapshot of load-step row i (its equilibrated state)."""
        col = self.load_steps()[ROW_SNAPSHOT]
        if not -col.shape[0] <= int(i) < col.shape[0]:
            raise IndexError(f"load step {i} out of range: {self.path} has {col.shape[0]} "
                             "recorded load steps")
        return self.snapshot(int(col[int(i)]))
