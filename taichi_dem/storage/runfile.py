"""The run file: one HDF5 file per run (``OUT/run.h5``), written live with h5py SWMR.

Layout (HOOMD-blue HDF5 writer style, every dataset resizable and chunked, all created up front
because SWMR forbids creating objects once ``swmr_mode`` is on)::

    /                   attrs: schema="taichi-dem-run", version, taichi_dem_version, units,
                               config_toml (the full TOML text), n_particles
    /config             attrs: the flattened config ("physics.radius" -> value, lists as arrays)
    /snapshots/         per frame (F,): step, time, load_step, kind (0 periodic, 1 load_step),
                        box (F,2), position (F,N,2), velocity (F,N,2), angular_velocity (F,N),
                        controller (F,K) (attr ``names``),
                        contact_start/contact_count (F,) into the concatenated
                        contact_pairs (M,2), contact_normal_force (M,),
                        contact_tangential_force (M,), contact_branch (M,2),
                        history_start/history_count (F,) into history_pairs (H,2),
                        history_displacement (H,2)
    /load_steps/        one (S,) dataset per column of :data:`LOAD_STEP_COLUMNS` (attr ``units``)

Crash safety: a frame is appended ragged data first, then the per-frame arrays, ``step`` last,
each dataset flushed in that order; a reader takes the number of complete frames from the
shortest per-frame dataset (normally ``step``), so it never sees a frame whose data is missing.
A load-step row is appended with ``index`` last, the same way. The file is created complete in a
temporary file and moved into place, then reopened directly in SWMR-write mode, so the file at
``path`` is always either complete-structured and readable by a SWMR reader, or absent.

Resume (``mode="resume"``) reopens the file; if a killed writer left the HDF5 status flags set
(HDF5 then refuses a write open: "file is already open for write ... h5clear"), the consistent
content is read through a SWMR read-only open and rewritten into a clean temporary file in the
same directory that replaces the original (``os.replace``). Partially written trailing frames and
load-step rows are dropped either way. This module never imports taichi.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import sys
import struct
import tempfile
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import h5py
import numpy as np

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None

from taichi_dem import __version__

SCHEMA = "taichi-dem-run"
SCHEMA_VERSION = 1
UNITS = ("SI: positions and branch vectors in m, velocities in m/s, angular velocities in rad/s, "
         "forces in N, 2D stresses and pressures in N/m, energies in J, time in s")

MODES = ("new", "overwrite", "resume")
KINDS = ("periodic", "load_step")

# load-step columns -> (dtype, units)
LOAD_STEP_COLUMNS: dict[str, tuple[str, str]] = {
    "index": ("i8", "1 (load step number, 0-based)"),
    "p_ext": ("f8", "N/m"),
    "P_star": ("f8", "1 (p_ext * 2R / F0)"),
    "p": ("f8", "N/m"),
    "sxx": ("f8", "N/m (compressive positive)"),
    "sxy": ("f8", "N/m (compressive positive)"),
    "syy": ("f8", "N/m (compressive positive)"),
    "e": ("f8", "1 (void ratio)"),
    "z": ("f8", "1 (mean coordination, all discs)"),
    "z_without_rattlers": ("f8", "1"),
    "rattler_fraction": ("f8", "1"),
    "max_overlap_over_R": ("f8", "1"),
    "kinetic_energy": ("f8", "J"),
    "equilibrated": ("i8", "bool (0/1)"),
    "steps": ("i8", "1 (steps used in this load step)"),
    "wall_s": ("f8", "s"),
    "snapshot": ("i8", "1 (index of its snapshot)"),
    "mu": ("f8", "1"),
}
# written last; the number of complete rows is the shortest column (normally this one)
_LOAD_STEP_LAST = "index"

# per-frame datasets: name -> (dtype, trailing shape as a function of N, K, units)
_FRAME_LAST = "step"
_RAGGED_CONTACT = {
    "contact_pairs": ("i8", (2,), "1 (disc indices, i < j)"),
    "contact_normal_force": ("f8", (), "N (positive = repulsive)"),
    "contact_tangential_force": ("f8", (), "N (along t = (-n_y, n_x))"),
    "contact_branch": ("f8", (2,), "m (minimum-image x_j - x_i)"),
}
_RAGGED_HISTORY = {
    "history_pairs": ("i8", (2,), "1 (disc indices)"),
    "history_displacement": ("f8", (2,), "m"),
}


def _frame_specs(n: int, k: int) -> dict[str, tuple[str, tuple, str]]:
    # insertion order == write order; "step" last
    return {
        "contact_start": ("i8", (), "1 (offset into contact_*)"),
        "contact_count": ("i8", (), "1"),
        "history_start": ("i8", (), "1 (offset into history_*)"),
        "history_count": ("i8", (), "1"),
        "box": ("f8", (2,), "m"),
        "position": ("f8", (n, 2), "m"),
        "velocity": ("f8", (n, 2), "m/s"),
        "angular_velocity": ("f8", (n,), "rad/s"),
        "controller": ("f8", (k,), "controller state (see attr names)"),
        "time": ("f8", (), "s"),
        "load_step": ("i8", (), "1 (-1 for none)"),
        "kind": ("i1", (), "0 periodic, 1 load_step"),
        "step": ("i8", (), "1 (global step count)"),
    }


_FRAME_NAMES = tuple(_frame_specs(1, 1))


class RunFileError(ValueError):
    """The run file is corrupt, not a taichi-dem run file, or does not match what was expected."""


# --------------------------------------------------------------------------------------------
# Snapshot
# --------------------------------------------------------------------------------------------

def _as(name: str, value: Any, dtype: str, shape: tuple, ragged: bool = False) -> np.ndarray:
    """Convert ``value`` to an array of ``shape`` (-1 = any length) or raise ValueError."""
    arr = np.asarray(value)
    if ragged and arr.size == 0:
        arr = arr.reshape((0,) + tuple(shape[1:]))
    ok = arr.ndim == len(shape) and all(s == -1 or a == s for a, s in zip(arr.shape, shape))
    if not ok:
        want = "(" + ", ".join("M" if s == -1 else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"Snapshot.{name}: shape {arr.shape}, expected {want}")
    if np.dtype(dtype).kind == "i" and arr.size and arr.dtype.kind not in "iub":
        if not np.all(np.equal(np.mod(arr, 1), 0)):
            raise ValueError(f"Snapshot.{name}: expected integer values, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=dtype)


@dataclass
class Snapshot:
    """One frame of a run. Arrays are converted to float64/int64 and their shapes checked."""

    step: int
    time: float
    load_step: int
    kind: str
    box: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    contact_pairs: np.ndarray
    contact_normal_force: np.ndarray
    contact_tangential_force: np.ndarray
    contact_branch: np.ndarray
    history_pairs: np.ndarray
    history_displacement: np.ndarray
    controller: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.step = int(self.step)
        self.time = float(self.time)
        self.load_step = int(self.load_step)
        if self.kind not in KINDS:
            raise ValueError(f"Snapshot.kind: {self.kind!r}, expected one of {KINDS}")
        self.box = _as("box", self.box, "f8", (2,))
        pos = np.asarray(self.position)
        if pos.ndim != 2 or pos.shape[1] != 2:
            raise ValueError(f"Snapshot.position: shape {pos.shape}, expected (N, 2)")
        n = pos.shape[0]
        self.position = _as("position", pos, "f8", (n, 2))
        self.velocity = _as("velocity", self.velocity, "f8", (n, 2))
        self.angular_velocity = _as("angular_velocity", self.angular_velocity, "f8", (n,))
        self.contact_pairs = _as("contact_pairs", self.contact_pairs, "i8", (-1, 2), ragged=True)
        m = self.contact_pairs.shape[0]
        self.contact_normal_force = _as("contact_normal_force", self.contact_normal_force, "f8", (m,), ragged=True)
        self.contact_tangential_force = _as("contact_tangential_force", self.contact_tangential_force, "f8", (m,), ragged=True)
        self.contact_branch = _as("contact_branch", self.contact_branch, "f8", (m, 2), ragged=True)
        self.history_pairs = _as("history_pairs", self.history_pairs, "i8", (-1, 2), ragged=True)
        h = self.history_pairs.shape[0]
        self.history_displacement = _as("history_displacement", self.history_displacement, "f8", (h, 2), ragged=True)
        for name, pairs in (("contact_pairs", self.contact_pairs), ("history_pairs", self.history_pairs)):
            if pairs.size and (pairs.min() < 0 or pairs.max() >= n):
                raise ValueError(f"Snapshot.{name}: disc index out of range [0, {n})")
        if m and np.any(self.contact_pairs[:, 0] >= self.contact_pairs[:, 1]):
            raise ValueError("Snapshot.contact_pairs: expected i < j in every pair")
        self.controller = {str(k): float(v) for k, v in dict(self.controller).items()}

    @property
    def n_particles(self) -> int:
        return int(self.position.shape[0])

    @property
    def n_contacts(self) -> int:
        return int(self.contact_pairs.shape[0])


# --------------------------------------------------------------------------------------------
# config flattening
# --------------------------------------------------------------------------------------------

_JSON_KEYS_ATTR = "__json_keys__"


def _flatten(config: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in config.items():
        key = str(key)
        if "." in key:
            raise ValueError(f"config key {prefix + key!r} contains '.', which the run file uses as separator")
        full = prefix + key
        if isinstance(value, dict):
            if value:
                out.update(_flatten(value, full + "."))
            else:
                out[full] = {}
        else:
            out[full] = value
    return out


def _attr_value(value: Any) -> tuple[Any, bool]:
    """(value to store as an HDF5 attribute, stored_as_json)."""
    if isinstance(value, (bool, np.bool_)):
        return np.bool_(value), False
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return np.int64(value), False
    if isinstance(value, (float, np.floating)):
        return np.float64(value), False
    if isinstance(value, str):
        return value, False
    if isinstance(value, (list, tuple)) and value:
        types = {type(v) for v in value}
        if types == {bool}:
            return np.array(value, dtype=bool), False
        if types == {int}:
            return np.array(value, dtype=np.int64), False
        if types == {float}:
            return np.array(value, dtype=np.float64), False
        if types == {str}:
            return np.array(value, dtype=h5py.string_dtype()), False
    if isinstance(value, np.ndarray) and value.dtype.kind in "biuf" and value.ndim == 1 and value.size:
        return value, False
    # empty lists/tables, nested or mixed lists, dates...: JSON text
    if isinstance(value, np.ndarray):
        value = value.tolist()
    return json.dumps(value, default=str), True


def _py(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray):
        return [_py(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _unflatten(attrs: h5py.AttributeManager) -> dict:
    json_keys = set(_py(attrs[_JSON_KEYS_ATTR])) if _JSON_KEYS_ATTR in attrs else set()
    out: dict = {}
    for full in sorted(attrs.keys()):
        if full == _JSON_KEYS_ATTR:
            continue
        value = _py(attrs[full])
        if full in json_keys:
            value = json.loads(value)
        node = out
        parts = full.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out


# --------------------------------------------------------------------------------------------
# file helpers
# --------------------------------------------------------------------------------------------

def _fapl() -> h5py.h5p.PropFAID:
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    # low bound v110: SWMR-capable formats, and the file stays readable by HDF5 >= 1.10 tools
    fapl.set_libver_bounds(h5py.h5f.LIBVER_V110, h5py.h5f.LIBVER_LATEST)
    return fapl


def _open_swmr_write(path: Path, wait_s: float = 5.0) -> h5py.File:
    """Open an existing file directly in SWMR-write mode (never in plain write mode)."""
    deadline = _time.monotonic() + wait_s
    while True:
        try:
            fid = h5py.h5f.open(os.fsencode(path), h5py.h5f.ACC_RDWR | h5py.h5f.ACC_SWMR_WRITE, _fapl())
            return h5py.File(fid)
        except OSError as exc:
            # "unable to lock file": another process (an HDF5 tool, a locking reader) has it open
            if "lock" not in str(exc) or _time.monotonic() > deadline:
                raise
            _time.sleep(0.05)


# --- liveness lock: a writer holds an OFD write lock on its run file (Linux; independent of the
# flock() locks HDF5 itself uses), released by the kernel when the writer dies, even by kill -9.

def _ofd_lock(fd: int) -> bool:
    """Try to take a non-blocking whole-file write lock on ``fd``; False if another holds one."""
    cmd = getattr(fcntl, "F_OFD_SETLK", None) if fcntl is not None else None
    if cmd is None:  # no OFD locks on this platform: no live-writer detection
        return True
    arg = struct.pack("@hhqqi4x", fcntl.F_WRLCK, os.SEEK_SET, 0, 0, 0)
    try:
        fcntl.fcntl(fd, cmd, arg)
        return True
    except OSError as exc:
        if exc.errno in (errno.EAGAIN, errno.EACCES):
            return False
        return True  # locking unsupported here (some network file systems): do not block


def _take_writer_lock(path: Path) -> int:
    fd = os.open(path, os.O_RDWR)
    if not _ofd_lock(fd):
        os.close(fd)
        raise RunFileError(f"run file {path} is being written by another live process "
                           f"(stop it before resuming or overwriting this run)")
    return fd


def _remove_stale_temps(path: Path) -> None:
    """Delete temporary files left by a writer killed while creating or recovering ``path``."""
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            fd = os.open(tmp, os.O_RDWR)
        except OSError:
            continue
        try:
            # locked = a live writer is about to move it into place; a tmp with no lock that is
            # seconds old is being built right now: leave both alone
            if _ofd_lock(fd) and _time.time() - tmp.stat().st_mtime > 60:
                tmp.unlink()
        except OSError:
            pass
        finally:
            os.close(fd)


def _check_not_live(path: Path) -> None:
    with contextlib.suppress(FileNotFoundError, PermissionError, IsADirectoryError):
        os.close(_take_writer_lock(path))


def _is_flags_error(exc: OSError) -> bool:
    msg = str(exc)
    return "already open for" in msg or "h5clear" in msg or "consistency flags" in msg


def _open_read(path: Path) -> h5py.File:
    """Read-only open that works on a closed file, a live SWMR file and a killed writer's file."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"run file {path} does not exist")
    if path.is_dir():
        raise RunFileError(f"run file {path} is a directory")
    # probe with a plain read open first: a SWMR read open skips HDF5's truncation check
    try:
        h5py.File(path, "r", locking=False).close()
    except OSError as exc:
        if not _is_flags_error(exc):  # flags set = a live or killed SWMR writer: read via SWMR
            raise RunFileError(f"cannot read run file {path}: not a readable HDF5 file "
                               f"(corrupt or truncated?): {exc}") from None
    last = ""
    for _ in range(20):
        try:
            return h5py.File(path, "r", swmr=True, locking=False)
        except OSError as exc:
            last = str(exc)
        # e.g. a non-SWMR writer holds it: retry briefly, then give up
        _time.sleep(0.05)
    raise RunFileError(f"cannot read run file {path}: {last}")


def _check_schema(f: h5py.File, path: Path) -> None:
    schema = _py(f.attrs.get("schema"))
    if schema != SCHEMA:
        raise RunFileError(f"{path} is not a taichi-dem run file: schema attribute is {schema!r}, "
                           f"expected {SCHEMA!r}")
    version = _py(f.attrs.get("version"))
    if version != SCHEMA_VERSION:
        raise RunFileError(f"{path}: run file schema version {version!r}, this taichi-dem "
                           f"({__version__}) reads version {SCHEMA_VERSION}")
    missing = [f"snapshots/{n}" for n in (*_FRAME_NAMES, *_RAGGED_CONTACT, *_RAGGED_HISTORY)
               if f"snapshots/{n}" not in f]
    missing += [f"load_steps/{n}" for n in LOAD_STEP_COLUMNS if f"load_steps/{n}" not in f]
    if missing or "config" not in f:
        raise RunFileError(f"{path}: incomplete run file, missing {', '.join(missing) or 'config'}")


def _refresh(ds: h5py.Dataset) -> None:
    with contextlib.suppress(Exception):
        ds.refresh()


def _consistent_lengths(f: h5py.File, refresh: bool = False) -> dict[str, int]:
    """Dataset path -> number of rows that belong to complete frames / load-step rows."""
    snaps, loads = f["snapshots"], f["load_steps"]
    if refresh:
        _refresh(snaps[_FRAME_LAST])  # the last-written first: the others are at least as long
        for n in _FRAME_NAMES:
            _refresh(snaps[n])
        for n in (*_RAGGED_CONTACT, *_RAGGED_HISTORY):
            _refresh(snaps[n])
        _refresh(loads[_LOAD_STEP_LAST])
        for n in LOAD_STEP_COLUMNS:
            _refresh(loads[n])
    nf = min(snaps[n].shape[0] for n in _FRAME_NAMES)
    if nf:
        nm = int(snaps["contact_start"][nf - 1] + snaps["contact_count"][nf - 1])
        nh = int(snaps["history_start"][nf - 1] + snaps["history_count"][nf - 1])
    else:
        nm = nh = 0
    ns = min(loads[n].shape[0] for n in LOAD_STEP_COLUMNS)
    if ns:
        # a load step whose snapshot is not complete is not complete either
        snap_col = loads["snapshot"][:ns]
        ok = snap_col < nf
        ns = int(np.argmin(ok)) if not ok.all() else ns
    out = {f"snapshots/{n}": nf for n in _FRAME_NAMES}
    out.update({f"snapshots/{n}": nm for n in _RAGGED_CONTACT})
    out.update({f"snapshots/{n}": nh for n in _RAGGED_HISTORY})
    out.update({f"load_steps/{n}": ns for n in LOAD_STEP_COLUMNS})
    return out


def _fsync(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _fsync_dir(directory: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _temp_path(path: Path, tag: str) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".{tag}.tmp", dir=path.parent)
    os.close(fd)
    return Path(tmp)


def _copy_attrs(src, dst) -> None:
    for k, v in src.attrs.items():
        dst.attrs[k] = v


def _rewrite_clean(path: Path) -> tuple[h5py.File, int]:
    """Replace a killed writer's file (status flags set) by a clean copy of its complete content.

    The copy is built in a temporary file of the same directory, put in SWMR-write mode and
    locked, then moved over ``path``; returns the open handle and its lock fd.
    """
    tmp = _temp_path(path, "recover")
    dst = None
    fd = -1
    try:
        dst = h5py.File(tmp, "w", libver=("v110", "latest"))
        with h5py.File(path, "r", swmr=True, locking=False) as src:
            _check_schema(src, path)
            lengths = _consistent_lengths(src, refresh=True)
            _copy_attrs(src, dst)
            for gname in ("config", "snapshots", "load_steps"):
                sg, dg = src[gname], dst.create_group(gname)
                _copy_attrs(sg, dg)
                for name, sd in sg.items():
                    n = lengths[f"{gname}/{name}"]
                    dd = dg.create_dataset(name, shape=(n,) + sd.shape[1:], maxshape=sd.maxshape,
                                           chunks=sd.chunks, dtype=sd.dtype,
                                           compression=sd.compression,
                                           compression_opts=sd.compression_opts)
                    _copy_attrs(sd, dd)
                    row_bytes = sd.dtype.itemsize * max(1, int(np.prod(sd.shape[1:], dtype=np.int64)))
                    step = max(1, (64 << 20) // row_bytes)
                    for i in range(0, n, step):
                        j = min(n, i + step)
                        dd[i:j] = sd[i:j]
        dst.swmr_mode = True
        dst.flush()
        _fsync(tmp)
        fd = _take_writer_lock(tmp)
        os.replace(tmp, path)
        _fsync_dir(path.parent)
        return dst, fd
    except BaseException:
        if dst is not None:
            with contextlib.suppress(Exception):
                dst.close()
        if fd >= 0:
            os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


# --------------------------------------------------------------------------------------------
# output path checks
# --------------------------------------------------------------------------------------------

def check_output_path(path: str | os.PathLike, mode: str = "new") -> Path:
    """Check, before any compute, that a run file can be written at ``path`` in ``mode``.

    Creates the parent directory if needed. Raises ``PermissionError`` (directory not
    writable), ``FileExistsError`` (mode "new" and the file exists), ``FileNotFoundError``
    (mode "resume" and no file), ``RunFileError`` (resume of a corrupt/foreign/other-version
    file), ``ValueError`` (unknown mode). Returns the path.
    """
    if mode not in MODES:
        raise ValueError(f"unknown run file mode {mode!r}, expected one of {MODES}")
    path = Path(path)
    if mode == "resume":
        if not path.exists():
            raise FileNotFoundError(f"cannot resume: run file {path} does not exist "
                                    f"(start a new run without --resume)")
        with _open_read(path) as f:
            _check_schema(f, path)
        _check_not_live(path)
    elif path.exists():
        if path.is_dir():
            raise FileExistsError(f"run file {path} exists and is a directory")
        if mode == "new":
            raise FileExistsError(f"run file {path} already exists: use --resume to continue it "
                                  f"or --overwrite to replace it")
        _check_not_live(path)
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as exc:
        raise PermissionError(f"cannot write run file {path}: output directory {parent} "
                              f"cannot be created (a path component is not a directory)") from exc
    except OSError as exc:
        raise PermissionError(f"cannot write run file {path}: cannot create output directory "
                              f"{parent}: {exc.strerror}") from exc
    if not parent.is_dir():
        raise PermissionError(f"cannot write run file {path}: {parent} is not a directory")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise PermissionError(f"cannot write run file {path}: output directory {parent} is not "
                              f"writable ({exc.strerror})") from exc
    if path.exists() and not os.access(path, os.W_OK):
        raise PermissionError(f"cannot write run file {path}: file is not writable")
    return path


# --------------------------------------------------------------------------------------------
# writer
# --------------------------------------------------------------------------------------------

def _create_structure(f: h5py.File, config: dict, config_toml: str, n: int, names: list[str]) -> None:
    f.attrs["schema"] = SCHEMA
    f.attrs["version"] = np.int64(SCHEMA_VERSION)
    f.attrs["taichi_dem_version"] = __version__
    f.attrs["units"] = UNITS
    f.attrs["config_toml"] = config_toml
    f.attrs["n_particles"] = np.int64(n)
    f.attrs["created"] = _time.strftime("%Y-%m-%dT%H:%M:%S%z")
    cg = f.create_group("config")
    json_keys = []
    for key, value in _flatten(config).items():
        stored, as_json = _attr_value(value)
        cg.attrs[key] = stored
        if as_json:
            json_keys.append(key)
    cg.attrs[_JSON_KEYS_ATTR] = np.array(json_keys, dtype=h5py.string_dtype())

    sg = f.create_group("snapshots")
    k = len(names)
    for name, (dtype, trailing, units) in _frame_specs(n, k).items():
        chunk_rows = 1 if int(np.prod(trailing, dtype=np.int64)) > 64 else 256
        chunks = (chunk_rows,) + tuple(max(1, t) for t in trailing)
        maxshape = (None,) + tuple(None if t == 0 else t for t in trailing)
        ds = sg.create_dataset(name, shape=(0,) + trailing, maxshape=maxshape, chunks=chunks, dtype=dtype)
        ds.attrs["units"] = units
    sg["controller"].attrs["names"] = np.array(list(names), dtype=h5py.string_dtype())
    sg["kind"].attrs["values"] = np.array(KINDS, dtype=h5py.string_dtype())
    for name, (dtype, trailing, units) in {**_RAGGED_CONTACT, **_RAGGED_HISTORY}.items():
        ds = sg.create_dataset(name, shape=(0,) + trailing, maxshape=(None,) + trailing,
                               chunks=(4096,) + trailing, dtype=dtype)
        ds.attrs["units"] = units
    sg.attrs["frame_count_from"] = _FRAME_LAST

    lg = f.create_group("load_steps")
    for name, (dtype, units) in LOAD_STEP_COLUMNS.items():
        ds = lg.create_dataset(name, shape=(0,), maxshape=(None,), chunks=(256,), dtype=dtype)
        ds.attrs["units"] = units
    lg.attrs["row_count_from"] = _LOAD_STEP_LAST


class RunWriter:
    """Live, crash-safe writer of a run file (see the module docstring).

    ``mode``: "new" (the file must not exist), "overwrite" (replace it), "resume" (reopen it,
    check schema/version/N/controller names, drop partial trailing data, keep appending;
    ``config``/``config_toml`` are then ignored: the file keeps the ones it was created with).
    """

    def __init__(self, path: str | os.PathLike, config: dict, config_toml: str, n_particles: int,
                 controller_names: Iterable[str], mode: str = "new") -> None:
        self.path = check_output_path(path, mode)
        self.n_particles = int(n_particles)
        self.controller_names = [str(c) for c in controller_names]
        if len(set(self.controller_names)) != len(self.controller_names):
            raise ValueError(f"duplicate controller names: {self.controller_names}")
        self._f: h5py.File | None = None
        self._lock_fd = -1
        if mode == "resume":
            self._f = self._open_resume()
        else:
            self._f = self._create(config, config_toml)
        snaps = self._f["snapshots"]
        self._snaps = snaps
        self._loads = self._f["load_steps"]
        self._nf = snaps[_FRAME_LAST].shape[0]
        self._nm = snaps["contact_pairs"].shape[0]
        self._nh = snaps["history_pairs"].shape[0]
        self._ns = self._loads[_LOAD_STEP_LAST].shape[0]

    # -- opening ---------------------------------------------------------------------------
    def _create(self, config: dict, config_toml: str) -> h5py.File:
        # built complete in a temporary file, switched to SWMR mode, then moved into place: a
        # reader never sees a half-created file nor a file open in plain (non-SWMR) write mode
        tmp = _temp_path(self.path, "new")
        f = None
        try:
            f = h5py.File(tmp, "w", libver=("v110", "latest"))
            _create_structure(f, config, config_toml, self.n_particles, self.controller_names)
            f.swmr_mode = True
            f.flush()
            _fsync(tmp)
            self._lock_fd = _take_writer_lock(tmp)
            os.replace(tmp, self.path)
            _fsync_dir(self.path.parent)
            return f
        except BaseException:
            if f is not None:
                with contextlib.suppress(Exception):
                    f.close()
            self._release_lock()
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise

    def _release_lock(self) -> None:
        if self._lock_fd >= 0:
            with contextlib.suppress(OSError):
                os.close(self._lock_fd)
            self._lock_fd = -1

    def _check_resume(self, f: h5py.File) -> None:
        _check_schema(f, self.path)
        n = _py(f.attrs.get("n_particles"))
        if n != self.n_particles:
            raise RunFileError(f"cannot resume {self.path}: it holds {n} particles, "
                               f"expected {self.n_particles}")
        names = _py(f["snapshots/controller"].attrs.get("names", np.array([], dtype=object)))
        if list(names) != self.controller_names:
            raise RunFileError(f"cannot resume {self.path}: controller names {list(names)}, "
                               f"expected {self.controller_names}")

    def _open_resume(self) -> h5py.File:
        with _open_read(self.path) as f:
            self._check_resume(f)
        self._lock_fd = _take_writer_lock(self.path)  # refuses while a live writer has it
        _remove_stale_temps(self.path)
        f = None
        try:
            try:
                f = _open_swmr_write(self.path)
            except OSError as exc:
                if not _is_flags_error(exc):
                    raise RunFileError(f"cannot open run file {self.path} for writing: {exc}") from exc
                # killed writer: status flags set; rewrite a clean copy (drops partial data)
                f, fd = _rewrite_clean(self.path)
                self._release_lock()
                self._lock_fd = fd
            self._check_resume(f)
            for key, n in _consistent_lengths(f).items():
                ds = f[key]
                if ds.shape[0] != n:
                    ds.resize(n, axis=0)
                    ds.flush()
            f.flush()
            return f
        except BaseException:
            if f is not None:
                with contextlib.suppress(Exception):
                    f.close()
            self._release_lock()
            raise

    # -- context manager -------------------------------------------------------------------
    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._f is not None:
            with contextlib.suppress(Exception):
                self._f.flush()
            self._f.close()
            self._f = None
        self._release_lock()

    def __del__(self) -> None:  # pragma: no cover
        with contextlib.suppress(Exception):
            self.close()

    @property
    def n_snapshots(self) -> int:
        return self._nf

    @property
    def n_load_steps(self) -> int:
        return self._ns

    # -- writing ---------------------------------------------------------------------------
    def _append(self, ds: h5py.Dataset, start: int, data: np.ndarray) -> None:
        end = start + data.shape[0]
        if ds.shape[0] != end:
            ds.resize(end, axis=0)
        if data.shape[0]:
            ds[start:end] = data
        ds.flush()

    def write_snapshot(self, snap: Snapshot) -> int:
        """Append a frame; returns its index."""
        if self._f is None:
            raise ValueError(f"run file {self.path} is closed")
        if not isinstance(snap, Snapshot):
            raise TypeError(f"write_snapshot expects a Snapshot, got {type(snap).__name__}")
        if snap.n_particles != self.n_particles:
            raise ValueError(f"Snapshot.position: {snap.n_particles} particles, the run file "
                             f"{self.path} holds {self.n_particles}")
        keys = set(snap.controller)
        if keys != set(self.controller_names):
            raise ValueError(f"Snapshot.controller keys {sorted(keys)}, expected "
                             f"{sorted(self.controller_names)} (fixed when the run file was created)")
        s, k = self._snaps, self._nf
        m, h = snap.n_contacts, snap.history_pairs.shape[0]
        # 1. ragged data
        self._append(s["contact_pairs"], self._nm, snap.contact_pairs)
        self._append(s["contact_normal_force"], self._nm, snap.contact_normal_force)
        self._append(s["contact_tangential_force"], self._nm, snap.contact_tangential_force)
        self._append(s["contact_branch"], self._nm, snap.contact_branch)
        self._append(s["history_pairs"], self._nh, snap.history_pairs)
        self._append(s["history_displacement"], self._nh, snap.history_displacement)
        # 2. per-frame data, in _frame_specs order, "step" last
        row = {
            "contact_start": np.int64(self._nm), "contact_count": np.int64(m),
            "history_start": np.int64(self._nh), "history_count": np.int64(h),
            "box": snap.box, "position": snap.position, "velocity": snap.velocity,
            "angular_velocity": snap.angular_velocity,
            "controller": np.array([snap.controller[c] for c in self.controller_names], dtype=np.float64),
            "time": np.float64(snap.time), "load_step": np.int64(snap.load_step),
            "kind": np.int8(KINDS.index(snap.kind)), "step": np.int64(snap.step),
        }
        for name in _FRAME_NAMES:
            self._append(s[name], k, np.asarray(row[name])[None, ...])
        self._f.flush()
        self._nm += m
        self._nh += h
        self._nf += 1
        return k

    def write_load_step(self, row: dict) -> int:
        """Append one load-step row (all of :data:`LOAD_STEP_COLUMNS`); returns its row index."""
        if self._f is None:
            raise ValueError(f"run file {self.path} is closed")
        unknown = sorted(set(row) - set(LOAD_STEP_COLUMNS))
        if unknown:
            raise ValueError(f"unknown load-step column(s) {unknown}; columns are {list(LOAD_STEP_COLUMNS)}")
        missing = [c for c in LOAD_STEP_COLUMNS if c not in row]
        if missing:
            raise ValueError(f"missing load-step column(s) {missing}")
        values = {}
        for c, (dtype, _) in LOAD_STEP_COLUMNS.items():
            v = row[c]
            try:
                values[c] = np.asarray(v, dtype=np.float64 if dtype == "f8" else None)
                if values[c].shape != ():
                    raise ValueError
                if dtype == "i8":
                    fv = float(values[c])
                    if not math.isfinite(fv) or fv != int(fv):
                        raise ValueError
                    values[c] = np.int64(int(fv))
            except (TypeError, ValueError):
                raise ValueError(f"load-step column {c!r}: expected a scalar "
                                 f"{'integer' if dtype == 'i8' else 'number'}, got {v!r}") from None
        k = self._ns
        order = [c for c in LOAD_STEP_COLUMNS if c != _LOAD_STEP_LAST] + [_LOAD_STEP_LAST]
        for c in order:
            self._append(self._loads[c], k, np.asarray(values[c])[None])
        self._f.flush()
        self._ns += 1
        return k


# --------------------------------------------------------------------------------------------
# reader
# --------------------------------------------------------------------------------------------

class RunReader:
    """Read a run file, also while its run is still writing it (SWMR read, refreshed)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._f = _open_read(self.path)
        try:
            _check_schema(self._f, self.path)
            a = self._f.attrs
            self.version: int = int(_py(a["version"]))
            self.config_toml: str = str(_py(a.get("config_toml", "")))
            self.taichi_dem_version: str = str(_py(a.get("taichi_dem_version", "")))
            self.units: str = str(_py(a.get("units", "")))
            self.config: dict = _unflatten(self._f["config"].attrs)
            self.n_particles: int = int(_py(a["n_particles"]))
            self.controller_names: list[str] = [str(x) for x in _py(
                self._f["snapshots/controller"].attrs.get("names", np.array([], dtype=object)))]
        except KeyError as exc:
            self._f.close()
            raise RunFileError(f"{self.path}: incomplete run file, missing {exc}") from None
        except BaseException:
            self._f.close()
            raise

    def __enter__(self) -> RunReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    @property
    def radius(self) -> float:
        try:
            return float(self.config["physics"]["radius"])
        except KeyError:
            raise RunFileError(f"{self.path}: config has no physics.radius") from None

    def _lengths(self) -> dict[str, int]:
        return _consistent_lengths(self._f, refresh=True)

    @property
    def n_snapshots(self) -> int:
        return self._lengths()["snapshots/step"]

    @property
    def n_load_steps(self) -> int:
        return self._lengths()["load_steps/index"]

    def load_steps(self) -> dict[str, np.ndarray]:
        ns = self._lengths()["load_steps/index"]
        return {c: self._f["load_steps"][c][:ns] for c in LOAD_STEP_COLUMNS}

    def frames(self) -> dict[str, np.ndarray]:
        """Per-frame scalars of the complete frames: step, time, load_step, kind (str array)."""
        nf = self._lengths()["snapshots/step"]
        s = self._f["snapshots"]
        out = {n: s[n][:nf] for n in ("step", "time", "load_step")}
        out["kind"] = np.array(KINDS, dtype=object)[s["kind"][:nf].astype(np.int64)]
        return out

    def snapshot(self, k: int) -> Snapshot:
        nf = self._lengths()["snapshots/step"]
        k = int(k)
        if not -nf <= k < nf:
            raise IndexError(f"snapshot {k} out of range: {self.path} has {nf} complete snapshots")
        k %= nf
        s = self._f["snapshots"]
        c0, cn = int(s["contact_start"][k]), int(s["contact_count"][k])
        h0, hn = int(s["history_start"][k]), int(s["history_count"][k])
        ctrl = s["controller"][k]
        return Snapshot(
            step=int(s["step"][k]), time=float(s["time"][k]), load_step=int(s["load_step"][k]),
            kind=KINDS[int(s["kind"][k])], box=s["box"][k], position=s["position"][k],
            velocity=s["velocity"][k], angular_velocity=s["angular_velocity"][k],
            contact_pairs=s["contact_pairs"][c0:c0 + cn],
            contact_normal_force=s["contact_normal_force"][c0:c0 + cn],
            contact_tangential_force=s["contact_tangential_force"][c0:c0 + cn],
            contact_branch=s["contact_branch"][c0:c0 + cn],
            history_pairs=s["history_pairs"][h0:h0 + hn],
            history_displacement=s["history_displacement"][h0:h0 + hn],
            controller={name: float(ctrl[i]) for i, name in enumerate(self.controller_names)},
        )

    def last_snapshot(self) -> Snapshot | None:
        """The last complete snapshot (for resume), or None if there is none."""
        return self.snapshot(-1) if self.n_snapshots else None

    def load_step_snapshot(self, i: int) -> Snapshot:
        ls = self.load_steps()
        ns = ls["index"].shape[0]
        if not -ns <= int(i) < ns:
            raise IndexError(f"load step {i} out of range: {self.path} has {ns} recorded load steps")
        return self.snapshot(int(ls["snapshot"][int(i)]))


# --------------------------------------------------------------------------------------------
# summary command
# --------------------------------------------------------------------------------------------

_SUMMARY_FIRST = ("index", "p_ext", "p", "P_star", "e", "z", "z_without_rattlers",
                  "rattler_fraction", "equilibrated", "steps", "wall_s")


def _json_value(col: str, v: Any) -> Any:
    if col == "equilibrated":
        return bool(v)
    if LOAD_STEP_COLUMNS[col][0] == "i8":
        return int(v)
    v = float(v)
    return v if math.isfinite(v) else None


def summary_command(path: str, as_json: bool = False) -> int:
    """Print the load-step table of a run file (one JSON object per line with ``as_json``)."""
    cols = list(_SUMMARY_FIRST) + [c for c in LOAD_STEP_COLUMNS if c not in _SUMMARY_FIRST]
    with RunReader(path) as run:
        ls = run.load_steps()
        nf = run.n_snapshots
        n = run.n_particles
    ns = ls["index"].shape[0]
    out = sys.stdout
    if as_json:
        for r in range(ns):
            out.write(json.dumps({c: _json_value(c, ls[c][r]) for c in cols}) + "\n")
        out.flush()
        return 0
    out.write(f"{path}: {n} discs, {nf} snapshots, {ns} load steps\n")
    if ns == 0:
        out.write("(no load step recorded yet)\n")
        return 0

    def fmt(c: str, v: Any) -> str:
        if c == "equilibrated":
            return "yes" if v else "no"
        if LOAD_STEP_COLUMNS[c][0] == "i8":
            return str(int(v))
        return f"{float(v):.4g}"

    cells = [[fmt(c, ls[c][r]) for c in cols] for r in range(ns)]
    widths = [max(len(c), *(len(row[j]) for row in cells)) for j, c in enumerate(cols)]
    out.write("  ".join(c.rjust(w) for c, w in zip(cols, widths)) + "\n")
    for row in cells:
        out.write("  ".join(v.rjust(w) for v, w in zip(row, widths)) + "\n")
    out.flush()
    return 0
