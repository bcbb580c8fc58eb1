"""Live, crash-safe writer of a run file (layout and consistency rules: :mod:`.schema`).

The file is created complete in a temporary file and moved into place, then reopened directly in
SWMR-write mode, so the file at ``path`` is always either complete-structured and readable by a
SWMR reader, or absent. The writer is generic over what it is handed: the controller names and
the load-step columns (name -> (dtype, units)) come from the caller (the protocol), HOOMD-blue's
HDF5 writer style.

Resume (``mode="resume"``) reopens the file; if a killed writer left the HDF5 status flags set
(HDF5 then refuses a write open: "file is already open for write ... h5clear"), the consistent
content is read through a SWMR read-only open and rewritten into a clean temporary file in the
same directory that replaces the original. Partially written trailing frames and load-step rows
are dropped either way. With ``replace_config=True`` a resume that hands a config different from
the stored one makes the same clean copy with the new config (root ``config_toml`` and the
``config`` group) and appends the replaced one to the root attribute ``config_history`` (JSON
list of {config_toml, config, load_steps, snapshots, replaced}: what the file held before, and
how many load steps and snapshots had been recorded under it); the file at ``path`` is the old
or the new one, never a mix.

A failed write (a full disk: HDF5 reports ENOSPC from a dataset write or flush) raises
:class:`RunWriteError` and leaves the writer failed. The frames written before stay complete
(the write order above), but the HDF5 library cannot close a file whose last write failed:
measured on h5py 3.16, ``close()`` then raises and the interpreter dies with SIGSEGV at exit
(exit code 139), and so does letting the handle be garbage-collected. A failed writer therefore
never closes its handles, nor lets Python free them (they are kept until the process ends); the
process reports and ends with ``os._exit`` (``taichi-dem run`` exits with code 4): a normal
interpreter exit would free them and crash.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import tempfile
import time
from pathlib import Path
from typing import Iterable, Mapping

import h5py
import numpy as np

from taichi_dem import __version__
from taichi_dem.storage import attrs, hdf5, locks
from taichi_dem.storage.durable import fsync_path, temp_path
from taichi_dem.storage.schema import (FRAME_LAST, FRAME_NAMES, HISTORY_ATTR, KINDS, MODES,
                                       RAGGED, RAGGED_CONTACT, RAGGED_HISTORY, ROW_LAST,
                                       ROW_SNAPSHOT, SCHEMA, SCHEMA_VERSION, UNITS, RunFileError,
                                       check_schema, column_names, consistent_lengths,
                                       frame_specs, py)
from taichi_dem.storage.snapshot import Snapshot

Columns = Mapping[str, tuple[str, str]]  # load-step column -> (dtype "i8" | "f8", units)
_UNCLOSABLE: list = []  # the HDF5 handles of failed writers, never freed (module docstring)


class RunWriteError(OSError):
    """Writing the run file failed (``errno``: ENOSPC for a full disk, when HDF5 said so).

    ``snapshots``: complete snapshots in the file; ``last``: (step, kind, load_step) of the last
    one, or None. See the module docstring for why the process should end with ``os._exit``.
    """

    def __init__(self, path: Path, cause: BaseException, snapshots: int, last):
        msg = str(cause)
        code = getattr(cause, "errno", None)
        if code is None:  # h5py wraps HDF5's errors in RuntimeError; the errno is in the text
            m = re.search(r"errno = (\d+)", msg)
            code = int(m.group(1)) if m else None
        why = os.strerror(code) if code else msg.splitlines()[0] if msg else type(cause).__name__
        super().__init__(code, f"writing run file {path} failed: {why}")
        self.snapshots = snapshots
        self.last = last


def check_output_path(path: str | os.PathLike, mode: str = "new") -> Path:
    """Check, before any compute, that a run file can be written at ``path`` in ``mode``.

    Creates the parent directory if needed. Raises ``PermissionError`` (directory not
    writable), ``FileExistsError`` (mode "new" and the file exists), ``FileNotFoundError``
    (mode "resume" and no file), ``RunFileError`` (resume of a corrupt/foreign/other-version
    file, or a live writer), ``ValueError`` (unknown mode). Returns the path.
    """
    if mode not in MODES:
        raise ValueError(f"unknown run file mode {mode!r}, expected one of {MODES}")
    path = Path(path)
    if mode == "resume":
        if not path.exists():
            raise FileNotFoundError(f"cannot resume: run file {path} does not exist "
                                    f"(start a new run without --resume)")
        with hdf5.open_read(path) as f:
            check_schema(f, path)
        locks.check_not_live(path)
    elif path.exists():
        if path.is_dir():
            raise FileExistsError(f"run file {path} exists and is a directory")
        if mode == "new":
            raise FileExistsError(f"run file {path} already exists: use --resume to continue it "
                                  f"or --overwrite to replace it")
        locks.check_not_live(path)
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


def _check_columns(columns: Columns) -> dict[str, tuple[str, str]]:
    cols = {str(k): (str(v[0]), str(v[1])) for k, v in columns.items()}
    missing = [c for c in (ROW_LAST, ROW_SNAPSHOT) if c not in cols]
    if missing:
        raise ValueError(f"load-step columns {list(cols)} lack the required {missing}")
    bad = {c: d for c, (d, _) in cols.items() if d not in ("i8", "f8")}
    if bad:
        raise ValueError(f"load-step column dtypes {bad}: allowed 'i8' or 'f8'")
    return cols


def _create_structure(f: h5py.File, config: dict, config_toml: str, n: int, names: list[str],
                      columns: dict[str, tuple[str, str]]) -> None:
    f.attrs.update({"schema": SCHEMA, "version": np.int64(SCHEMA_VERSION),
                    "taichi_dem_version": __version__, "units": UNITS, "config_toml": config_toml,
                    "n_particles": np.int64(n), "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    attrs.write_config(f.create_group("config").attrs, config)
    sg = f.create_group("snapshots")
    for name, (dtype, trailing, units) in frame_specs(n, len(names)).items():
        chunk_rows = 1 if int(np.prod(trailing, dtype=np.int64)) > 64 else 256
        chunks = (chunk_rows,) + tuple(max(1, t) for t in trailing)
        maxshape = (None,) + tuple(None if t == 0 else t for t in trailing)
        ds = sg.create_dataset(name, shape=(0,) + trailing, maxshape=maxshape, chunks=chunks, dtype=dtype)
        ds.attrs["units"] = units
    sg["controller"].attrs["names"] = np.array(list(names), dtype=h5py.string_dtype())
    sg["kind"].attrs["values"] = np.array(KINDS, dtype=h5py.string_dtype())
    for name, (dtype, trailing, units) in {**RAGGED_CONTACT, **RAGGED_HISTORY}.items():
        ds = sg.create_dataset(name, shape=(0,) + trailing, maxshape=(None,) + trailing,
                               chunks=(4096,) + trailing, dtype=dtype)
        ds.attrs["units"] = units
    sg.attrs["frame_count_from"] = FRAME_LAST
    lg = f.create_group("load_steps")
    for name, (dtype, units) in columns.items():
        ds = lg.create_dataset(name, shape=(0,), maxshape=(None,), chunks=(256,), dtype=dtype)
        ds.attrs["units"] = units
    lg.attrs["columns"] = np.array(list(columns), dtype=h5py.string_dtype())
    lg.attrs["row_count_from"] = ROW_LAST


def _same_config(a: dict, b: dict) -> bool:
    """Whether two nested config dicts hold the same values (tuples and lists alike)."""
    def norm(d):
        return json.dumps({k: list(v) if isinstance(v, tuple) else v
                           for k, v in attrs.flatten(d).items()}, sort_keys=True)
    return norm(a) == norm(b)


def _rewrite_clean(path: Path, config: tuple[dict, str] | None = None) -> tuple[h5py.File, int]:
    """Replace ``path`` by a clean copy of its complete content: a killed writer's file (status
    flags set), or any file whose config is replaced (``config`` = (dict, TOML text); the old one
    goes to the ``config_history`` attribute).

    The copy is built in a temporary file of the same directory, put in SWMR-write mode and
    locked, then moved over ``path``; returns the open handle and its lock fd.
    """
    tmp = temp_path(path, "recover")
    dst = None
    fd = -1
    try:
        dst = h5py.File(tmp, "w", libver=("v110", "latest"))
        with h5py.File(path, "r", swmr=True, locking=False) as src:
            check_schema(src, path)
            lengths = consistent_lengths(src, refresh=True)
            dst.attrs.update(src.attrs)
            for gname in ("config", "snapshots", "load_steps"):
                sg, dg = src[gname], dst.create_group(gname)
                if gname == "config" and config is not None:
                    _replace_config(src, dst, dg, config, lengths)
                else:
                    dg.attrs.update(sg.attrs)
                for name, sd in sg.items():
                    n = lengths[f"{gname}/{name}"]
                    dd = dg.create_dataset(name, shape=(n,) + sd.shape[1:], maxshape=sd.maxshape,
                                           chunks=sd.chunks, dtype=sd.dtype,
                                           compression=sd.compression,
                                           compression_opts=sd.compression_opts)
                    dd.attrs.update(sd.attrs)
                    row_bytes = sd.dtype.itemsize * max(1, int(np.prod(sd.shape[1:], dtype=np.int64)))
                    step = max(1, (64 << 20) // row_bytes)
                    for i in range(0, n, step):
                        j = min(n, i + step)
                        dd[i:j] = sd[i:j]
        dst.swmr_mode = True
        dst.flush()
        fsync_path(tmp)
        fd = locks.take_writer_lock(tmp)
        os.replace(tmp, path)
        fsync_path(path.parent)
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


def _replace_config(src: h5py.File, dst: h5py.File, group: h5py.Group, config: tuple[dict, str],
                    lengths: dict[str, int]) -> None:
    """Write ``config`` into the copy ``dst`` and append the replaced one to its history."""
    history = json.loads(py(src.attrs.get(HISTORY_ATTR, "[]")))
    history.append({"config_toml": str(py(src.attrs.get("config_toml", ""))),
                    "config": attrs.read_config(src["config"].attrs),
                    "load_steps": lengths.get(f"load_steps/{ROW_LAST}", 0),
                    "snapshots": lengths[f"snapshots/{FRAME_LAST}"],
                    "replaced": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    dst.attrs[HISTORY_ATTR] = json.dumps(history, default=str)
    dst.attrs["config_toml"] = config[1]
    attrs.write_config(group.attrs, config[0])


class RunWriter(hdf5.Handle):
    """Live, crash-safe writer of a run file (see the module docstring).

    ``controller_names``: the per-frame controller values every Snapshot carries;
    ``load_step_columns``: name -> (dtype "i8" | "f8", units), must include ``index`` and
    ``snapshot``. ``mode``: "new" (the file must not exist), "overwrite" (replace it), "resume"
    (reopen it, check schema/version/N/controller names/columns, drop partial trailing data,
    keep appending; ``config``/``config_toml`` are then not written, the file keeps the ones it
    was created with, unless ``replace_config``: then a different ``config`` replaces the stored
    one, which goes to the history, see the module docstring).
    """

    def __init__(self, path: str | os.PathLike, config: dict, config_toml: str, n_particles: int,
                 controller_names: Iterable[str], load_step_columns: Columns,
                 mode: str = "new", replace_config: bool = False) -> None:
        self.path = check_output_path(path, mode)
        self.n_particles = int(n_particles)
        self.controller_names = [str(c) for c in controller_names]
        if len(set(self.controller_names)) != len(self.controller_names):
            raise ValueError(f"duplicate controller names: {self.controller_names}")
        self.columns = _check_columns(load_step_columns)
        self._f: h5py.File | None = None
        self._lock_fd = -1
        self.failed: RunWriteError | None = None
        new_config = (config, config_toml) if replace_config else None
        self._f = self._open_resume(new_config) if mode == "resume" else self._create(config, config_toml)
        # the dataset handles, opened once: none is freed (and so closed by HDF5) after a failed
        # write (see the module docstring)
        snaps, loads = self._f["snapshots"], self._f["load_steps"]
        self._snaps = {name: snaps[name] for name in (*FRAME_NAMES, *RAGGED)}
        self._loads = {c: loads[c] for c in self.columns}
        self._nf = self._snaps[FRAME_LAST].shape[0]
        self._nm = self._snaps["contact_pairs"].shape[0]
        self._nh = self._snaps["history_pairs"].shape[0]
        self._ns = self._loads[ROW_LAST].shape[0]
        self.last: tuple[int, str, int] | None = None  # (step, kind, load_step) of the last frame
        if self._nf:
            k = self._nf - 1
            self.last = (int(self._snaps["step"][k]), KINDS[int(self._snaps["kind"][k])],
                         int(self._snaps["load_step"][k]))

    # -- opening ---------------------------------------------------------------------------
    def _create(self, config: dict, config_toml: str) -> h5py.File:
        # built complete in a temporary file, switched to SWMR mode, then moved into place: a
        # reader never sees a half-created file nor a file open in plain (non-SWMR) write mode
        tmp = temp_path(self.path, "new")
        f = None
        try:
            f = h5py.File(tmp, "w", libver=("v110", "latest"))
            _create_structure(f, config, config_toml, self.n_particles, self.controller_names,
                              self.columns)
            f.swmr_mode = True
            f.flush()
            fsync_path(tmp)
            self._lock_fd = locks.take_writer_lock(tmp)
            os.replace(tmp, self.path)
            fsync_path(self.path.parent)
            return f
        except BaseException:
            self._abandon(f)
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise

    def _release_lock(self) -> None:
        if self._lock_fd >= 0:
            with contextlib.suppress(OSError):
                os.close(self._lock_fd)
            self._lock_fd = -1

    def _check_resume(self, f: h5py.File) -> None:
        check_schema(f, self.path)
        n = py(f.attrs.get("n_particles"))
        if n != self.n_particles:
            raise RunFileError(f"cannot resume {self.path}: it holds {n} particles, "
                               f"expected {self.n_particles}")
        names = py(f["snapshots/controller"].attrs.get("names", np.array([], dtype=object)))
        if list(names) != self.controller_names:
            raise RunFileError(f"cannot resume {self.path}: controller names {list(names)}, "
                               f"expected {self.controller_names}")
        stored = {c: np.dtype(f["load_steps"][c].dtype).str[1:] for c in column_names(f)}
        given = {c: np.dtype(d).str[1:] for c, (d, _) in self.columns.items()}
        if stored != given:
            raise RunFileError(f"cannot resume {self.path}: load-step columns {stored}, "
                               f"expected {given}")

    def _open_resume(self, new_config: tuple[dict, str] | None) -> h5py.File:
        with hdf5.open_read(self.path) as f:
            self._check_resume(f)
            if new_config is not None and _same_config(attrs.read_config(f["config"].attrs),
                                                       new_config[0]):
                new_config = None
        self._lock_fd = locks.take_writer_lock(self.path)  # refuses while a live writer has it
        locks.remove_stale_temps(self.path)
        f = None
        try:
            if new_config is None:
                try:
                    f = hdf5.open_swmr_write(self.path)
                except OSError as exc:
                    if not hdf5.is_flags_error(exc):
                        raise RunFileError(f"cannot open run file {self.path} for writing: "
                                           f"{exc}") from exc
            if f is None:
                # killed writer (status flags set) or a new config: rewrite a clean copy (drops
                # partial data)
                f, fd = _rewrite_clean(self.path, new_config)
                self._release_lock()
                self._lock_fd = fd
            self._check_resume(f)
            for key, n in consistent_lengths(f).items():
                ds = f[key]
                if ds.shape[0] != n:
                    ds.resize(n, axis=0)
                    ds.flush()
            f.flush()
            return f
        except BaseException:
            self._abandon(f)
            raise

    # -- closing ---------------------------------------------------------------------------
    def close(self) -> None:
        """Flush and close; a failed writer (or a failing final flush: RunWriteError) leaves the
        HDF5 handle open (module docstring) and releases only its lock."""
        if self._f is not None and self.failed is None:
            try:
                self._f.flush()
            except (OSError, RuntimeError) as exc:
                self._release_lock()
                raise self._fail(exc) from exc
        if self.failed is None:
            super().close()
        self._release_lock()

    def _fail(self, exc: BaseException) -> RunWriteError:
        """Mark the writer failed by ``exc``; its handles are kept for the life of the process
        (freeing them closes them: module docstring), even once the writer itself is freed."""
        self.failed = RunWriteError(self.path, exc, self._nf, self.last)
        _UNCLOSABLE.append((self._f, self._snaps, self._loads))
        return self.failed

    def _abandon(self, f: h5py.File | None) -> None:
        """Close a half-opened file and release the lock after a failed open."""
        if f is not None:
            with contextlib.suppress(Exception):
                f.close()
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
    def _check_open(self) -> None:
        if self.failed is not None:
            raise ValueError(f"run file {self.path}: an earlier write failed ({self.failed})")
        if self._f is None:
            raise ValueError(f"run file {self.path} is closed")

    def _append(self, ds: h5py.Dataset, start: int, data: np.ndarray) -> None:
        end = start + data.shape[0]
        if ds.shape[0] != end:
            ds.resize(end, axis=0)
        if data.shape[0]:
            ds[start:end] = data
        ds.flush()

    def write_snapshot(self, snap: Snapshot) -> int:
        """Append a frame; returns its index."""
        self._check_open()
        if not isinstance(snap, Snapshot):
            raise TypeError(f"write_snapshot expects a Snapshot, got {type(snap).__name__}")
        if snap.n_particles != self.n_particles:
            raise ValueError(f"Snapshot.state.position: {snap.n_particles} particles, the run file "
                             f"{self.path} holds {self.n_particles}")
        keys = set(snap.controller)
        if keys != set(self.controller_names):
            raise ValueError(f"Snapshot.controller keys {sorted(keys)}, expected "
                             f"{sorted(self.controller_names)} (fixed when the run file was created)")
        try:
            return self._write_frame(snap)
        except (OSError, RuntimeError) as exc:  # h5py: RuntimeError("... errno = 28 ...")
            raise self._fail(exc) from exc

    def _write_frame(self, snap: Snapshot) -> int:
        s, k, st, c = self._snaps, self._nf, snap.state, snap.contacts
        m, h = len(c), st.history_pairs.shape[0]
        # 1. ragged data
        for name, data in (("contact_pairs", c.pairs), ("contact_normal_force", c.normal_force),
                           ("contact_tangential_force", c.tangential_force),
                           ("contact_branch", c.branch)):
            self._append(s[name], self._nm, data)
        self._append(s["history_pairs"], self._nh, st.history_pairs)
        self._append(s["history_displacement"], self._nh, st.history_displacement)
        # 2. per-frame data, in frame_specs order, "step" last
        row = {
            "contact_start": np.int64(self._nm), "contact_count": np.int64(m),
            "history_start": np.int64(self._nh), "history_count": np.int64(h),
            "box": st.box, "rate": st.rate, "position": st.position, "velocity": st.velocity,
            "angular_velocity": st.angular_velocity,
            "controller": np.array([snap.controller[n] for n in self.controller_names], dtype=np.float64),
            "time": np.float64(st.time), "load_step": np.int64(snap.load_step),
            "kind": np.int8(KINDS.index(snap.kind)), "step": np.int64(st.step),
        }
        for name in FRAME_NAMES:
            self._append(s[name], k, np.asarray(row[name])[None, ...])
        self._f.flush()
        self._nm += m
        self._nh += h
        self._nf += 1
        self.last = (int(st.step), snap.kind, int(snap.load_step))
        return k

    def write_load_step(self, row: dict) -> int:
        """Append one load-step row (every column given at creation); returns its row index."""
        self._check_open()
        unknown = sorted(set(row) - set(self.columns))
        if unknown:
            raise ValueError(f"unknown load-step column(s) {unknown}; columns are {list(self.columns)}")
        missing = [c for c in self.columns if c not in row]
        if missing:
            raise ValueError(f"missing load-step column(s) {missing}")
        values = {}
        for c, (dtype, _) in self.columns.items():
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
        try:
            for c in [c for c in self.columns if c != ROW_LAST] + [ROW_LAST]:
                self._append(self._loads[c], k, np.asarray(values[c])[None])
            self._f.flush()
        except (OSError, RuntimeError) as exc:
            raise self._fail(exc) from exc
        self._ns += 1
        return k
