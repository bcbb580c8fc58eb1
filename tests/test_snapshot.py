"""Run file (taichi_dem/storage): round trips, live SWMR reading, kill -9 + resume, errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from taichi_dem import cli
from taichi_dem.state import Contacts, State
from taichi_dem.storage.reader import RunReader
from taichi_dem.storage.schema import SCHEMA_VERSION, RunFileError
from taichi_dem.storage.snapshot import Snapshot
from taichi_dem.storage.writer import RunWriter, check_output_path

sys.path.insert(0, str(Path(__file__).parent))
import _snapshot_worker as W  # noqa: E402

WORKER = str(Path(__file__).parent / "_snapshot_worker.py")
ENV = {**os.environ, "PYTHONPATH": str(Path(__file__).parent) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def _write(path, n_frames, mode="new", start=0):
    W.write(str(path), n_frames, 0.0, mode=mode, start=start)


# ------------------------------------------------------------------------------ round trips

def test_round_trip_snapshots_and_load_steps(tmp_path):
    p = tmp_path / "run.h5"
    with RunWriter(p, W.CONFIG, W.TOML, W.N, W.NAMES, W.COLUMNS) as w:
        for k in range(6):
            assert w.write_snapshot(W.make_snapshot(k)) == k
            if k % 2:
                assert w.write_load_step(W.load_row(k // 2, k)) == k // 2
        assert w.n_snapshots == 6 and w.n_load_steps == 3
    with RunReader(p) as run:
        assert run.version == SCHEMA_VERSION
        assert run.n_particles == W.N and run.radius == 1.0e-6
        assert run.n_snapshots == 6
        counts = []
        for k in range(6):
            s = run.snapshot(k)
            assert W.same(s, W.make_snapshot(k)), k
            counts.append(s.n_contacts)
            assert s.contacts.pairs.dtype == np.int64 and s.contacts.pairs.shape == (s.n_contacts, 2)
        assert 0 in counts and max(counts) == 3  # zero-contact frames included
        assert W.same(run.snapshot(-1), W.make_snapshot(5))
        assert W.same(run.last_snapshot(), W.make_snapshot(5))
        ls = run.load_steps()
        assert set(ls) == set(W.COLUMNS)
        assert list(ls["index"]) == [0, 1, 2]
        assert list(ls["snapshot"]) == [1, 3, 5]
        assert ls["equilibrated"].dtype.kind == "i" and list(ls["equilibrated"]) == [0, 1, 0]
        np.testing.assert_allclose(ls["p_ext"], [0.5, 1.5, 2.5])
        assert W.same(run.load_step_snapshot(1), W.make_snapshot(3))
        assert W.same(run.load_step_snapshot(-1), W.make_snapshot(5))
        with pytest.raises(IndexError):
            run.snapshot(6)
        with pytest.raises(IndexError):
            run.load_step_snapshot(3)


def test_schema_layout(tmp_path):
    p = tmp_path / "run.h5"
    _write(p, 3)
    with h5py.File(p, "r") as f:
        assert f.attrs["schema"] == "taichi-dem-run" and f.attrs["version"] == SCHEMA_VERSION
        assert "taichi_dem_version" in f.attrs and "SI" in f.attrs["units"]
        assert f.attrs["config_toml"] == W.TOML
        assert f["config"].attrs["physics.radius"] == 1.0e-6
        s = f["snapshots"]
        assert s["position"].shape == (3, W.N, 2) and s["position"].maxshape == (None, W.N, 2)
        assert s["step"].shape == (3,) and s["step"].chunks is not None
        assert s["kind"].dtype == np.int8 and list(s["kind"][:]) == [0, 1, 0]
        assert list(s["controller"].attrs["names"]) == W.NAMES and s["controller"].shape == (3, 2)
        assert s["contact_pairs"].shape == (int(s["contact_count"][:].sum()), 2)
        assert list(s["contact_start"][:]) == [0, 0, 1]
        for c in W.COLUMNS:
            assert f["load_steps"][c].maxshape == (None,) and "units" in f["load_steps"][c].attrs


def test_empty_run_and_no_controller(tmp_path):
    p = tmp_path / "run.h5"
    with RunWriter(p, {"physics": {"radius": 2.0}}, "", 3, [], W.COLUMNS):
        pass
    with RunReader(p) as run:
        assert run.n_snapshots == 0 and run.last_snapshot() is None
        assert all(v.shape == (0,) for v in run.load_steps().values())
    with RunWriter(p, {}, "", 3, [], W.COLUMNS, mode="resume") as w:
        z = np.zeros((3, 2))
        w.write_snapshot(Snapshot(State(z, z, np.zeros(3), [1, 1], [0, 0]), Contacts([], [], [], [])))
    with RunReader(p) as run:
        s = run.snapshot(0)
        assert s.controller == {} and s.contacts.pairs.shape == (0, 2) and s.state.history_displacement.shape == (0, 2)


def test_config_round_trip(tmp_path):
    cfg = {
        "physics": {"radius": 5.0e-7, "k_n": 0.1, "dlvo": {"A": 1e-20, "on": True}},
        "system": {"n": 900, "seed": 7, "name": "dense"},
        "program": {"P_star": [0.02, 0.04, 0.08], "steps": [1, 2, 3], "tags": ["a", "b"],
                    "flags": [True, False]},
        "mixed": [1, 2.5], "nested": [[1, 2], [3]], "tables": [{"a": 1}, {"a": 2}],
        "empty_list": [], "empty_table": {}, "top": 1.5,
    }
    toml_text = '# a comment\n[physics]\nradius = 5.0e-7  # m\n\n[program]\nP_star = [0.02, 0.04]\n'
    p = tmp_path / "run.h5"
    with RunWriter(p, cfg, toml_text, 2, ["x"], W.COLUMNS):
        pass
    with RunReader(p) as run:
        assert run.config == cfg
        assert run.config_toml == toml_text
        assert run.radius == 5.0e-7
        assert isinstance(run.config["system"]["n"], int)
        assert isinstance(run.config["physics"]["dlvo"]["on"], bool)
    with h5py.File(p, "r") as f:  # flattened, lists as arrays
        a = f["config"].attrs
        assert a["physics.dlvo.A"] == 1e-20
        np.testing.assert_allclose(a["program.P_star"], [0.02, 0.04, 0.08])
    with pytest.raises(ValueError, match="a.b"):
        RunWriter(tmp_path / "bad.h5", {"x": {"a.b": 1}}, "", 2, [], W.COLUMNS)


# ------------------------------------------------------------------------------ live + crash

def test_reader_subprocess_sees_growing_consistent_file(tmp_path):
    """A reader process follows a writer process: every complete frame it sees is the one written,
    and it sees the file grow, because the writer waits after frames 10, 20 and 30 until the
    reader has seen them (events, not deadlines: a loaded machine only makes it slower)."""
    p = tmp_path / "run.h5"
    n_frames, gates = 40, [10, 20, 30]
    writer = subprocess.Popen([sys.executable, WORKER, "write", str(p), str(n_frames), "0.02",
                               ",".join(map(str, gates))], env=ENV, stdin=subprocess.PIPE,
                              stdout=subprocess.DEVNULL, text=True)
    reader = subprocess.Popen([sys.executable, WORKER, "read", str(p), str(n_frames), "600"],
                              env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = []
    try:
        for line in reader.stdout:
            assert line.strip().isdigit(), line  # "BAD ..." from the reader
            seen.append(int(line))
            if gates and seen[-1] == gates[0]:
                writer.stdin.write("go\n")
                writer.stdin.flush()
                gates.pop(0)
        assert reader.wait(timeout=60) == 0, reader.stderr.read()[-2000:]
        assert writer.wait(timeout=60) == 0
    finally:
        for proc in (writer, reader):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert not gates, f"the reader never saw the frame counts {gates}: {seen}"
    assert seen == sorted(seen), "frame count went backwards"
    assert seen[-1] == n_frames and {10, 20, 30} <= set(seen)


def test_kill9_then_resume(tmp_path):
    p = tmp_path / "run.h5"
    proc = subprocess.Popen([sys.executable, WORKER, "killme", str(p), "5"], env=ENV,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    # the killed writer left the status flags set: a plain HDF5 write open is refused
    with pytest.raises(OSError, match="already open"):
        h5py.File(p, "r+")
    # ... but the reader (SWMR read) sees the 5 complete frames and the 2 complete load steps
    with RunReader(p) as run:
        assert run.n_snapshots == 5 and len(run.load_steps()["index"]) == 2
        assert W.same(run.last_snapshot(), W.make_snapshot(4))
    check_output_path(p, "resume")
    stale = tmp_path / ".run.h5.abc.recover.tmp"  # as left by a writer killed while recovering
    stale.write_bytes(b"partial")
    os.utime(stale, (1e9, 1e9))
    with RunWriter(p, W.CONFIG, W.TOML, W.N, W.NAMES, W.COLUMNS, mode="resume") as w:
        assert w.n_snapshots == 5 and w.n_load_steps == 2
        for k in range(5, 8):
            assert w.write_snapshot(W.make_snapshot(k)) == k
            if k % 2:
                w.write_load_step(W.load_row(k // 2, k))
    with h5py.File(p, "r+") as f:  # flags cleared: a plain write open works again
        s = f["snapshots"]
        assert s["step"].shape == (8,)
        assert s["contact_pairs"].shape[0] == s["contact_start"][-1] + s["contact_count"][-1]
        assert s["history_pairs"].shape[0] == s["history_start"][-1] + s["history_count"][-1]
        assert all(f["load_steps"][c].shape == (4,) for c in W.COLUMNS)
    with RunReader(p) as run:
        assert run.n_snapshots == 8
        for k in range(8):
            assert W.same(run.snapshot(k), W.make_snapshot(k)), k
        ls = run.load_steps()
        assert list(ls["index"]) == [0, 1, 2, 3] and list(ls["snapshot"]) == [1, 3, 5, 7]
        assert run.config == W.CONFIG and run.config_toml == W.TOML
    assert [x.name for x in tmp_path.iterdir()] == ["run.h5"]  # no temp files left behind


def test_resume_clean_file_appends(tmp_path):
    p = tmp_path / "run.h5"
    _write(p, 3)
    _write(p, 2, mode="resume", start=3)
    with RunReader(p) as run:
        assert run.n_snapshots == 5
        assert all(W.same(run.snapshot(k), W.make_snapshot(k)) for k in range(5))
        assert list(run.load_steps()["snapshot"]) == [1, 3]


# ------------------------------------------------------------------------------ errors

def test_existing_file_new_mode(tmp_path):
    p = tmp_path / "run.h5"
    _write(p, 1)
    with pytest.raises(FileExistsError, match=r"--resume.*--overwrite") as e:
        RunWriter(p, W.CONFIG, W.TOML, W.N, W.NAMES, W.COLUMNS)
    assert str(p) in str(e.value)
    with pytest.raises(FileExistsError):
        check_output_path(p, "new")
    # overwrite replaces it
    with RunWriter(p, W.CONFIG, W.TOML, W.N, W.NAMES, W.COLUMNS, mode="overwrite"):
        pass
    with RunReader(p) as run:
        assert run.n_snapshots == 0


def test_unwritable_directory(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    for mode in ("new", "overwrite"):
        with pytest.raises(PermissionError, match="file") as e:
            check_output_path(blocker / "out" / "run.h5", mode)
        assert str(blocker / "out" / "run.h5") in str(e.value)
    with pytest.raises(PermissionError):
        RunWriter(blocker / "run.h5", {}, "", 1, [], W.COLUMNS)
    # and a missing directory is created
    assert check_output_path(tmp_path / "a" / "b" / "run.h5", "new").parent.is_dir()


def test_resume_missing_file(tmp_path):
    p = tmp_path / "run.h5"
    with pytest.raises(FileNotFoundError, match="run.h5"):
        check_output_path(p, "resume")
    with pytest.raises(FileNotFoundError):
        RunWriter(p, W.CONFIG, W.TOML, W.N, W.NAMES, W.COLUMNS, mode="resume")
    with pytest.raises(FileNotFoundError):
        RunReader(p)


def test_corrupt_files(tmp_path):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"this is not an HDF5 file" * 100)
    good = tmp_path / "good.h5"
    _write(good, 3)
    trunc = tmp_path / "trunc.h5"
    trunc.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = 1
    for bad in (junk, trunc, foreign):
        with pytest.raises(RunFileError, match=bad.name):
            RunReader(bad)
        with pytest.raises(RunFileError, match=bad.name):
            check_output_path(bad, "resume")
        with pytest.raises(RunFileError):
            RunWriter(bad, W.CONFIG, W.TOML, W.N, W.NAMES, W.COLUMNS, mode="resume")
    assert issubclass(RunFileError, ValueError)


def test_wrong_version(tmp_path):
    p = tmp_path / "run.h5"
    _write(p, 1)
    with h5py.File(p, "r+") as f:
        f.attrs["version"] = SCHEMA_VERSION + 1
    with pytest.raises(RunFileError, match=rf"version {SCHEMA_VERSION + 1}.*version {SCHEMA_VERSION}"):
        RunReader(p)
    with pytest.raises(RunFileError, match="version"):
        RunWriter(p, W.CONFIG, W.TOML, W.N, W.NAMES, W.COLUMNS, mode="resume")


def test_resume_mismatch(tmp_path):
    p = tmp_path / "run.h5"
    _write(p, 2)
    with pytest.raises(RunFileError, match=rf"{W.N} particles, expected {W.N + 1}") as e:
        RunWriter(p, W.CONFIG, W.TOML, W.N + 1, W.NAMES, W.COLUMNS, mode="resume")
    assert str(p) in str(e.value)
    with pytest.raises(RunFileError, match="controller names"):
        RunWriter(p, W.CONFIG, W.TOML, W.N, ["other"], W.COLUMNS, mode="resume")
    with pytest.raises(RunFileError, match="load-step columns"):
        RunWriter(p, W.CONFIG, W.TOML, W.N, W.NAMES, {**W.COLUMNS, "extra": ("f8", "1")},
                  mode="resume")
    with pytest.raises(RunFileError, match="load-step columns"):
        RunWriter(p, W.CONFIG, W.TOML, W.N, W.NAMES, {**W.COLUMNS, "steps": ("f8", "1")},
                  mode="resume")
    with RunReader(p) as run:  # untouched
        assert run.n_snapshots == 2


def test_columns_are_those_handed_in(tmp_path):
    """The writer stores the caller's load-step columns (order, dtype, units); the reader
    returns exactly those; the two linking columns are required."""
    cols = {"snapshot": ("i8", "1"), "zeta": ("f8", "J"), "index": ("i8", "1"), "a": ("i8", "m")}
    p = tmp_path / "run.h5"
    with RunWriter(p, {}, "", W.N, [], cols) as w:
        w.write_snapshot(Snapshot(W.make_snapshot(0).state, W.make_snapshot(0).contacts))
        w.write_load_step({"snapshot": 0, "zeta": 2.5, "index": 0, "a": 7})
    with RunReader(p) as run:
        assert run.columns == {"snapshot": "1", "zeta": "J", "index": "1", "a": "m"}
        t = run.load_steps()
        assert list(t) == ["snapshot", "zeta", "index", "a"]
        assert t["a"].dtype == np.int64 and t["zeta"].dtype == np.float64 and t["zeta"][0] == 2.5
        assert np.array_equal(run.snapshot(0).state.rate, W.make_snapshot(0).state.rate)
    for missing in ("index", "snapshot"):
        with pytest.raises(ValueError, match=missing):
            RunWriter(tmp_path / f"no_{missing}.h5", {}, "", W.N, [],
                      {k: v for k, v in cols.items() if k != missing})
    with pytest.raises(ValueError, match="dtypes"):
        RunWriter(tmp_path / "bad.h5", {}, "", W.N, [], {**cols, "s": ("U8", "")})


def test_bad_snapshot_shapes():
    good = W.make_snapshot(3)
    st = {f: getattr(good.state, f) for f in good.state.__dataclass_fields__}
    ct = {f: getattr(good.contacts, f) for f in good.contacts.__dataclass_fields__}
    cases = {
        "position": np.zeros((7, 3)),
        "velocity": np.zeros((6, 2)),
        "angular_velocity": np.zeros((7, 1)),
        "box": np.zeros(3),
        "rate": np.zeros(1),
        "history_displacement": np.zeros((5, 2)),
    }
    for name, bad in cases.items():
        with pytest.raises(ValueError, match=rf"State\.{name}: shape \(.*expected"):
            State(**{**st, name: bad})
    for name, bad in {"pairs": np.zeros((3, 3), dtype=int), "normal_force": np.zeros(2),
                      "branch": np.zeros((3,))}.items():
        with pytest.raises(ValueError, match=rf"Contacts\.{name}: shape \(.*expected"):
            Contacts(**{**ct, name: bad})
    with pytest.raises(ValueError, match="kind"):
        Snapshot(good.state, good.contacts, kind="other")
    with pytest.raises(ValueError, match="i < j"):
        Contacts(**{**ct, "pairs": good.contacts.pairs[:, ::-1]})
    with pytest.raises(ValueError, match="out of range"):
        Snapshot(good.state, Contacts(**{**ct, "pairs": good.contacts.pairs + 10}))
    with pytest.raises(TypeError, match="State"):
        Snapshot(st, good.contacts)


def test_writer_rejects_bad_rows(tmp_path):
    with RunWriter(tmp_path / "run.h5", W.CONFIG, W.TOML, W.N, W.NAMES, W.COLUMNS) as w:
        with pytest.raises(ValueError, match="'bogus'"):
            w.write_load_step({**W.load_row(0, 0), "bogus": 1.0})
        row = W.load_row(0, 0)
        del row["mu"]
        with pytest.raises(ValueError, match="'mu'"):
            w.write_load_step(row)
        with pytest.raises(ValueError, match="'steps'"):
            w.write_load_step({**W.load_row(0, 0), "steps": 1.5})
        snap = W.make_snapshot(0)
        with pytest.raises(ValueError, match="controller"):
            w.write_snapshot(Snapshot(snap.state, snap.contacts, controller={"p_target": 1.0}))
        z = np.zeros((3, 2))
        with pytest.raises(ValueError, match="particles"):
            w.write_snapshot(Snapshot(State(z, z, np.zeros(3), [1, 1], [0, 0]), Contacts([], [], [], []),
                                      controller={"p_target": 0.0, "strain_rate": 0.0}))
        assert w.n_snapshots == 0 and w.n_load_steps == 0
    with RunReader(tmp_path / "run.h5") as run:
        assert run.n_snapshots == 0 and len(run.load_steps()["index"]) == 0


# ------------------------------------------------------------------------------ summary

def test_summary_json_and_table(tmp_path, capsys):
    p = tmp_path / "run.h5"
    _write(p, 6)
    assert cli.main(["summary", str(p), "--json"]) == 0
    lines = capsys.readouterr().out.splitlines()
    rows = [json.loads(x) for x in lines]
    assert len(rows) == 3
    assert set(rows[0]) == set(W.COLUMNS)
    assert [r["index"] for r in rows] == [0, 1, 2]
    assert [r["equilibrated"] for r in rows] == [False, True, False]
    assert rows[1]["p_ext"] == 1.5 and rows[1]["steps"] == 1001 and isinstance(rows[1]["steps"], int)
    assert cli.main(["summary", str(p)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "3 load steps" in out[0]
    header, body = out[1], out[2:]
    assert len(body) == 3 and "p_ext" in header and "equilibrated" in header
    assert len({len(x) for x in [header, *body]}) == 1  # aligned


def test_summary_cli_and_nan(tmp_path):
    p = tmp_path / "run.h5"
    with RunWriter(p, W.CONFIG, W.TOML, W.N, W.NAMES, W.COLUMNS) as w:
        w.write_snapshot(W.make_snapshot(0))
        w.write_load_step({**W.load_row(0, 0), "mu": float("nan")})
    r = subprocess.run([sys.executable, "-m", "taichi_dem.cli", "summary", str(p), "--json"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    row = json.loads(r.stdout.splitlines()[0])
    assert row["mu"] is None  # NaN is not valid JSON
    r = subprocess.run([sys.executable, "-m", "taichi_dem.cli", "summary", str(tmp_path / "nope.h5")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "nope.h5" in r.stderr


# ------------------------------------------------------------------------------ hardening

def test_kill9_at_random_points_during_writes(tmp_path):
    """kill -9 lands wherever the writer is (inside a write, between writes); resume is exact."""
    for trial, after in enumerate((3, 8)):
        p = tmp_path / f"run{trial}.h5"
        proc = subprocess.Popen([sys.executable, WORKER, "write", str(p), "100000", "0"], env=ENV,
                                stdout=subprocess.PIPE, text=True)
        try:
            while True:  # wait until the file holds `after` frames
                line = proc.stdout.readline()
                assert line, "writer exited early"
                if int(line) >= after:
                    break
        finally:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        with RunReader(p) as run:
            n = run.n_snapshots
            assert n >= after
            assert all(W.same(run.snapshot(k), W.make_snapshot(k)) for k in range(n))
        with RunWriter(p, W.CONFIG, W.TOML, W.N, W.NAMES, W.COLUMNS, mode="resume") as w:
            assert w.n_snapshots == n
            w.write_snapshot(W.make_snapshot(n))
        with RunReader(p) as run:
            assert run.n_snapshots == n + 1
            assert all(W.same(run.snapshot(k), W.make_snapshot(k)) for k in range(n + 1))
            ls = run.load_steps()
            assert list(ls["index"]) == list(range(len(ls["index"])))
            assert np.all(ls["snapshot"] < n + 1)


def test_live_writer_refuses_resume_and_overwrite(tmp_path):
    p = tmp_path / "run.h5"
    proc = subprocess.Popen([sys.executable, WORKER, "killme", str(p), "2"], env=ENV,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        for mode in ("resume", "overwrite"):
            with pytest.raises(RunFileError, match="another live process"):
                RunWriter(p, W.CONFIG, W.TOML, W.N, W.NAMES, W.COLUMNS, mode=mode)
        with RunReader(p) as run:  # reading a live file is fine
            assert run.n_snapshots == 2
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    with RunWriter(p, W.CONFIG, W.TOML, W.N, W.NAMES, W.COLUMNS, mode="resume") as w:  # dead now: allowed
        assert w.n_snapshots == 2


def test_open_reader_does_not_block_resume(tmp_path):
    p = tmp_path / "run.h5"
    _write(p, 2)
    with RunReader(p) as run:
        assert run.n_snapshots == 2
        subprocess.run([sys.executable, WORKER, "resume", str(p), "2", "2"], env=ENV, check=True, timeout=60)
        assert run.n_snapshots == 4  # the reader follows the resumed writer (SWMR refresh)
        assert W.same(run.snapshot(3), W.make_snapshot(3))
