"""Subprocess helper for tests/test_snapshot.py: a live writer, a live reader, a writer to kill.

usage: python _snapshot_worker.py write PATH N_FRAMES SLEEP_S [G1,G2,...]
                                  (after frame G_k, waits for a line on stdin)
       python _snapshot_worker.py resume PATH N_FRAMES START
       python _snapshot_worker.py read PATH N_FRAMES TIMEOUT_S
       python _snapshot_worker.py killme PATH N_FRAMES      (writes, leaves a partial frame, waits)
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from taichi_dem.state import Contacts, State
from taichi_dem.storage.reader import RunReader
from taichi_dem.storage.snapshot import Snapshot
from taichi_dem.storage.writer import RunWriter

N = 7
NAMES = ["p_target", "strain_rate"]
# the writer stores whatever columns it is handed; "index" and "snapshot" are required
COLUMNS = {"index": ("i8", "1"), "p_ext": ("f8", "N/m"), "p": ("f8", "N/m"),
           "equilibrated": ("i8", "bool"), "steps": ("i8", "1"), "snapshot": ("i8", "1"),
           "mu": ("f8", "1")}
CONFIG = {"physics": {"radius": 1.0e-6, "mu": 0.3}, "system": {"n": N}}
TOML = "[physics]\nradius = 1.0e-6\nmu = 0.3\n\n[system]\nn = 7\n"


def make_snapshot(k: int) -> Snapshot:
    """Deterministic frame k: content is a function of k so a reader can check it."""
    rng = np.random.default_rng(k)
    m = k % 4  # 0..3 contacts, including zero
    i = np.arange(m)
    pairs = np.stack([i, i + 1 + (k % 3)], axis=1)
    h = (k + 1) % 3
    hp = np.stack([np.arange(h), np.arange(h) + 2], axis=1)
    state = State(position=rng.random((N, 2)), velocity=rng.random((N, 2)),
                  angular_velocity=rng.random(N), box=[1.0 + k, 2.0], rate=[-1e3 * k, 2e3],
                  step=100 * k, time=1e-3 * k, history_pairs=hp,
                  history_displacement=rng.random((h, 2)))
    contacts = Contacts(pairs=pairs, normal_force=rng.random(m) - 0.5,
                        tangential_force=rng.random(m) - 0.5, branch=rng.random((m, 2)))
    return Snapshot(state=state, contacts=contacts, kind="load_step" if k % 2 else "periodic",
                    load_step=k // 2 if k % 2 else -1,
                    controller={"p_target": float(k), "strain_rate": -0.5 * k})


def load_row(i: int, snapshot: int) -> dict:
    row = {c: float(i) + 0.5 for c in COLUMNS}
    row.update(index=i, equilibrated=i % 2, steps=1000 + i, snapshot=snapshot)
    return row


def same(a: Snapshot, b: Snapshot) -> bool:
    if (a.kind, a.load_step, a.controller) != (b.kind, b.load_step, b.controller):
        return False
    if (a.state.step, a.state.time) != (b.state.step, b.state.time):
        return False
    arrays = [(getattr(a.state, f), getattr(b.state, f)) for f in
              ("box", "rate", "position", "velocity", "angular_velocity", "history_pairs",
               "history_displacement")]
    arrays += [(getattr(a.contacts, f), getattr(b.contacts, f)) for f in
               ("pairs", "normal_force", "tangential_force", "branch")]
    return all(x.shape == y.shape and np.array_equal(x, y) for x, y in arrays)


def write(path: str, n_frames: int, sleep_s: float, mode: str = "new", start: int = 0,
          progress: bool = False, gates: tuple[int, ...] = ()) -> None:
    with RunWriter(path, CONFIG, TOML, N, NAMES, COLUMNS, mode=mode) as w:
        for k in range(start, start + n_frames):
            w.write_snapshot(make_snapshot(k))
            if k % 2:
                w.write_load_step(load_row(k // 2, k))
            if progress:
                print(k + 1, flush=True)
            if k + 1 in gates:  # a reader has to see this many frames before the next one
                sys.stdin.readline()
            if sleep_s:
                time.sleep(sleep_s)


def read(path: str, n_frames: int, timeout_s: float) -> None:
    t0 = time.monotonic()
    while True:
        try:
            run = RunReader(path)
            break
        except (FileNotFoundError, ValueError):
            if time.monotonic() - t0 > timeout_s:
                raise
            time.sleep(0.01)
    with run:
        while time.monotonic() - t0 < timeout_s:
            ls = run.load_steps()  # before n: rows only refer to frames complete by then
            n = run.n_snapshots
            if len(ls["index"]) and ls["snapshot"][-1] >= n:
                print("BAD load step", flush=True)
                sys.exit(4)
            if n:
                # every complete frame must be exactly what the writer wrote
                for k in {0, n // 2, n - 1}:
                    if not same(run.snapshot(k), make_snapshot(k)):
                        print(f"BAD frame {k} of {n}", flush=True)
                        sys.exit(3)
            print(n, flush=True)
            if n >= n_frames:
                return
            time.sleep(0.005)
    sys.exit(5)


def killme(path: str, n_frames: int) -> None:
    w = RunWriter(path, CONFIG, TOML, N, NAMES, COLUMNS)
    for k in range(n_frames):
        w.write_snapshot(make_snapshot(k))
        if k % 2:
            w.write_load_step(load_row(k // 2, k))
    # a frame interrupted half-way: ragged data and some per-frame data, no "step"
    snap = make_snapshot(n_frames)
    s = w._snaps
    w._append(s["contact_pairs"], w._nm, np.array([[0, 1], [1, 2], [2, 3]]))
    w._append(s["contact_normal_force"], w._nm, np.ones(3))
    w._append(s["position"], w._nf, snap.state.position[None])
    # and a load-step row interrupted half-way (no "index")
    w._append(w._loads["p"], w._ns, np.array([9.0]))
    w._f.flush()
    print("ready", flush=True)
    time.sleep(60)
    os._exit(1)


if __name__ == "__main__":
    cmd, path = sys.argv[1], sys.argv[2]
    if cmd == "write":
        gates = tuple(int(g) for g in sys.argv[5].split(",")) if len(sys.argv) > 5 else ()
        write(path, int(sys.argv[3]), float(sys.argv[4]), progress=True, gates=gates)
    elif cmd == "resume":
        write(path, int(sys.argv[3]), 0.0, mode="resume", start=int(sys.argv[4]))
    elif cmd == "read":
        read(path, int(sys.argv[3]), float(sys.argv[4]))
    elif cmd == "killme":
        killme(path, int(sys.argv[3]))
    else:
        sys.exit(f"unknown command {cmd}")
