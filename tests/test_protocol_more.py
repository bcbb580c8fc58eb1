"""The oedometer run beyond tests/test_protocol.py: a run stopped by a SimulationError (exit 3,
the last good state, the log), the initial state it keeps (system.aspect, system.initial_speed),
the CLI's backend overrides and numerics.precision = "f32" end to end, the backend's own
errors, resume on the parallel kernel with rendering on and of a finished run, a reader process
opening the live run file at points the run pauses at, and the shipped configs.

Tiny scenes (N = 40); runs that need another Taichi runtime (threads, precision) are
subprocesses, the others share the session's 1-thread f64 runtime.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from taichi_dem import cli
from taichi_dem import config as config_mod
from taichi_dem.engine import backend
from taichi_dem.engine.model import build_model
from taichi_dem.pictures import postprocess
from taichi_dem.pictures.render import render_snapshot
from taichi_dem.protocol.initial import random_loose, thermal_velocities
from taichi_dem.protocol.oedometer import Oedometer
from taichi_dem.tools.sweep import load_sweep
from taichi_dem.storage.reader import RunReader
from _small_run import SMALL  # two load steps of a small cohesive sample (tests/_small_run.py)

HERE = Path(__file__).parent
ROOT = HERE.parent
WORKER = HERE / "_protocol_worker.py"
CLI = [sys.executable, "-m", "taichi_dem.cli"]

# rms initial speed 6e-3 m/s = 0.1 R/dt: most discs move more than the 0.05 R per step guard
BLOW_UP = """
[system]
n = 40
packing_fraction = 0.3
aspect = 2.0
seed = 2
initial_speed = 6e-3
[loading]
P_star = [0.5]
[output]
render = false
"""


def _write(tmp: Path, name: str, text: str) -> Path:
    tmp.mkdir(parents=True, exist_ok=True)
    p = tmp / f"{name}.toml"
    p.write_text(text)
    return p


def _same_run(a_path, b_path, wall=True):
    """Assert two run files hold the same load-step table and snapshots, bit for bit."""
    with RunReader(a_path) as a, RunReader(b_path) as b:
        ta, tb = a.load_steps(), b.load_steps()
        assert set(ta) == set(tb)
        for col in ta:
            if col != "wall_s" or wall:
                assert np.array_equal(ta[col], tb[col], equal_nan=True), col
        assert a.n_snapshots == b.n_snapshots
        for j in range(a.n_snapshots):
            sa, sb = a.snapshot(j), b.snapshot(j)
            assert (sa.step, sa.kind, sa.load_step) == (sb.step, sb.kind, sb.load_step)
            for f in ("box", "rate", "position", "velocity", "angular_velocity", "history_pairs",
                      "history_displacement"):
                assert np.array_equal(getattr(sa.state, f), getattr(sb.state, f)), (j, f)
            for f in ("pairs", "normal_force", "tangential_force"):
                assert np.array_equal(getattr(sa.contacts, f), getattr(sb.contacts, f)), (j, f)


# ---------------------------------------------------------------------------------- blow-up
def test_simulation_error_exit_3_last_good_state_and_log(tmp_path, capsys):
    """The first step moves discs faster than the guard: exit status 3, the message on stderr,
    OUT/last_good_state.npz holding the state before the step (the protocol's initial state:
    a box of aspect 2, Gaussian velocities of rms speed initial_speed, no net momentum) and the
    ERROR line in the log."""
    cfg_path = _write(tmp_path, "blow", BLOW_UP)
    cfg = config_mod.load(cfg_path)
    out = tmp_path / "out"
    assert cli.main(["run", str(cfg_path), "--out", str(out), "--quiet"]) == 3
    err = capsys.readouterr().err
    assert "taichi-dem run: simulation stopped at step 1: a disc moved more than 0.05 R" in err
    assert "The last good state (step 0)" in err
    s = cfg.system
    pos, box = random_loose(s.n, cfg.physics.radius, s.packing_fraction, s.aspect, s.seed)
    v0 = thermal_velocities(s.n, s.initial_speed, s.seed)
    last = np.load(out / "last_good_state.npz")
    assert int(last["step"]) == 0 and float(last["time"]) == 0.0
    np.testing.assert_array_equal(last["box"], box)
    assert last["box"][1] / last["box"][0] == pytest.approx(2.0, rel=1e-12)
    np.testing.assert_array_equal(last["position"], pos)
    np.testing.assert_array_equal(last["velocity"], v0)
    assert math.sqrt(np.mean(np.sum(last["velocity"] ** 2, 1))) == pytest.approx(6e-3, rel=1e-12)
    np.testing.assert_allclose(last["velocity"].sum(0), 0.0, atol=1e-15)
    np.testing.assert_array_equal(last["angular_velocity"], np.zeros(s.n))
    log = (out / "log.txt").read_text()
    assert re.search(r"ERROR: simulation stopped at step 1: .* Saved it to .*last_good_state\.npz",
                     log)
    with RunReader(out / "run.h5") as run:  # closed cleanly, nothing half written
        assert run.n_snapshots == 0 and run.n_load_steps == 0


# ---------------------------------------------------------------------------------- backend
_PROBE = ("import json, sys\n"
          "from taichi_dem import cli\n"
          "from taichi_dem.engine import backend\n"
          "rc = cli.main(sys.argv[1:])\n"
          "print(json.dumps([rc, list(backend.current())]))\n")


def test_cli_threads_and_arch_overrides_and_f32_end_to_end(tmp_path):
    """A run in its own process: --threads 2 and --arch cpu replace the config's backend (it asks
    for vulkan and 1 thread) in the Taichi runtime and in the run file; numerics.precision = "f32"
    runs to equilibrium with every stored state in single precision."""
    text = SMALL.replace("P_star = [0.5, 1.0]", "P_star = [0.5]") + \
        '[numerics]\nprecision = "f32"\n[backend]\narch = "vulkan"\nthreads = 1\n'
    cfg_path = _write(tmp_path, "f32", text)
    out = tmp_path / "out"
    res = subprocess.run([sys.executable, "-c", _PROBE, "run", str(cfg_path), "--out", str(out),
                          "--quiet", "--no-render", "--threads", "2", "--arch", "cpu"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    rc, current = json.loads(res.stdout.splitlines()[-1])
    assert rc == 0 and current == ["cpu", 2, "f32", False, backend.compile_mode()]
    with RunReader(out / "run.h5") as run:
        assert run.config["backend"]["threads"] == 2 and run.config["backend"]["arch"] == "cpu"
        t = run.load_steps()
        assert t["equilibrated"].tolist() == [1]
        assert abs(t["p"][0] - t["p_ext"][0]) <= 0.01 * t["p_ext"][0]
        for k in range(run.n_snapshots):
            st = run.snapshot(k).state
            for f in ("position", "velocity", "angular_velocity", "box"):
                a = getattr(st, f)
                assert np.array_equal(a.astype(np.float32).astype(np.float64), a), (k, f)


@pytest.fixture()
def no_compute(monkeypatch):
    """Any Simulation built (i.e. compute started) fails the test."""
    from taichi_dem.engine import simulation

    def boom(*a, **k):
        raise AssertionError("a Simulation was built before the error")

    monkeypatch.setattr(simulation.Simulation, "__init__", boom)


@pytest.mark.parametrize("flag, value, match", [
    ("--threads", "0", r"--threads: 0 is not allowed: must be >= 1"),  # by the argument parser
    ("--arch", "tpu", r"\[backend\] arch = 'tpu': allowed \('cpu', 'cuda', 'vulkan', 'gpu'\)"),
])
def test_bad_backend_override_is_refused_before_compute(tmp_path, capsys, no_compute, flag,
                                                        value, match):
    cfg_path = _write(tmp_path, "small", SMALL)
    argv = ["run", str(cfg_path), "--out", str(tmp_path / "out"), flag, value]
    try:
        rc = cli.main(argv)
    except SystemExit as exc:  # argparse's own refusal
        rc = exc.code
    assert rc == 2
    assert re.search(match, capsys.readouterr().err)
    assert not (tmp_path / "out" / "run.h5").exists()


def test_backend_init_refuses_bad_arch_and_precision_and_keeps_the_runtime():
    before = backend.current()
    with pytest.raises(ValueError, match=r"backend arch = 'tpu': allowed \['cpu', 'cuda', 'gpu', 'vulkan'\]"):
        backend.init("tpu", 1, "f64")
    with pytest.raises(ValueError, match=r"precision = 'f16': allowed 'f64' or 'f32'"):
        backend.init("cpu", 1, "f16")
    assert backend.current() == before == ("cpu", 1, "f64", False, backend.compile_mode())


def test_backend_init_puts_numpy_blas_on_one_thread():
    """backend.init (here with 2 Taichi threads) leaves numpy's BLAS on one thread: its sums do
    not depend on the thread or core count, and no BLAS thread spins beside the run."""
    code = ("import json, numpy, threadpoolctl\n"
            "from taichi_dem.engine import backend\n"
            "backend.init('cpu', 2, 'f64')\n"
            "print(json.dumps([p['num_threads'] for p in threadpoolctl.threadpool_info()"
            " if p['user_api'] == 'blas']))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    blas = json.loads(proc.stdout.strip().splitlines()[-1])
    assert blas and set(blas) == {1}


# ---------------------------------------------------------------------------------- resume
@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted SMALL run: serial kernel, nothing rendered."""
    out = tmp_path_factory.mktemp("reference")
    cfg = config_mod.load(_write(out, "small", SMALL))
    Oedometer(cfg, out, mode="overwrite", quiet=True, render=False).run()
    return out


def test_resume_on_parallel_kernel_with_rendering_then_resume_finished(reference, tmp_path,
                                                                        monkeypatch):
    """Killed mid-load-step while rendering on the parallel kernel, resumed from the CLI with
    rendering: the run file is bitwise the uninterrupted serial-kernel run; every frame, before
    and after the kill, is the frame of its stored snapshot; the post-processing is called for
    the run (cells, figures, report: 50 s here, tested in test_protocol.py). Resuming the
    finished run then changes nothing."""
    post = []
    monkeypatch.setattr(postprocess, "post_process", lambda *a, **k: post.append((a, k)))
    text = SMALL.replace("render = false", "render = true") + '[backend]\nkernel = "parallel"\n'
    cfg_path = _write(tmp_path, "par", text)
    out = tmp_path / "run"
    res = subprocess.run([sys.executable, str(WORKER), "killafter", str(cfg_path), str(out), "3",
                          "render"], capture_output=True, text=True, timeout=600)
    assert res.returncode == -signal.SIGKILL, res.stderr[-3000:]
    with RunReader(out / "run.h5") as run:
        assert run.n_snapshots == 3 and run.n_load_steps == 0
    frames = out / "frames"
    before = sorted(p.name for p in frames.glob("frame_*.png"))
    assert before == ["frame_000001000.png", "frame_000002000.png", "frame_000003000.png"]
    assert cli.main(["run", str(cfg_path), "--out", str(out), "--resume", "--quiet"]) == 0
    _same_run(out / "run.h5", reference / "run.h5", wall=False)
    cfg = config_mod.load(cfg_path)
    with RunReader(out / "run.h5") as run:
        assert run.config["backend"]["kernel"] == "parallel"
        steps = {run.snapshot(k).step: k for k in range(run.n_snapshots)}
        names = sorted(p.name for p in frames.glob("frame_*.png"))
        assert len(names) > len(before)
        for name in names:  # the periodic frames render the periodic snapshots
            step = int(name[6:15])
            want = render_snapshot(run.snapshot(steps[step]), run.radius,
                                   size=cfg.output.frame_size, caption=f"step {step}")
            np.testing.assert_array_equal(iio.imread(frames / name)[..., :3], want[..., :3], name)
        for i in range(run.n_load_steps):
            want = render_snapshot(run.load_step_snapshot(i), run.radius,
                                   size=cfg.output.frame_size, caption=f"load_step_{i:02d}")
            np.testing.assert_array_equal(iio.imread(frames / f"load_step_{i:02d}.png")[..., :3],
                                          want[..., :3])
        np.testing.assert_array_equal(iio.imread(frames / "latest.png"),
                                      iio.imread(frames / f"load_step_{run.n_load_steps - 1:02d}.png"))
    assert post == [((str(out), "run.h5"), {"quiet": True})]
    # resuming the finished run: nothing to do, nothing changed
    shutil.copy(out / "run.h5", tmp_path / "finished.h5")
    assert cli.main(["run", str(cfg_path), "--out", str(out), "--resume", "--quiet",
                     "--no-render"]) == 0
    _same_run(out / "run.h5", tmp_path / "finished.h5")
    assert (out / "log.txt").read_text().count("resumed from snapshot") == 2


# ---------------------------------------------------------------------------------- live reading
_READ_SNAPSHOT = ("import sys\n"
                  "from taichi_dem.storage.reader import RunReader\n"
                  "with RunReader(sys.argv[1]) as r:\n"
                  "    s = r.snapshot(-1)\n"
                  "    print(r.n_snapshots, r.n_load_steps, s.step, s.state.position.shape[0])\n")


def test_reader_processes_read_the_live_run_file(tmp_path):
    """The run pauses (inside the writing process, file open for SWMR writing) after its 2nd and
    9th snapshots; at each pause `taichi-dem summary --json` and an h5py reader process see exactly
    what was written so far, then the run goes on and finishes."""
    text = SMALL.replace("window = 300", "window = 1000000").replace(
        "max_steps = 100000", "max_steps = 6000")  # never calm: 6 periodic + 1 per load step
    cfg_path = _write(tmp_path, "live", text)
    out = tmp_path / "out"
    run_file = out / "run.h5"
    writer = subprocess.Popen([sys.executable, str(WORKER), "pauseafter", str(cfg_path), str(out),
                               "2,9"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    seen = []
    try:
        for k in (2, 9):
            line = writer.stdout.readline()
            while line.startswith("[Taichi]"):  # its banner
                line = writer.stdout.readline()
            assert line.strip() == f"paused {k}", line
            snap = subprocess.run([sys.executable, "-c", _READ_SNAPSHOT, str(run_file)],
                                  capture_output=True, text=True, timeout=120)
            summary = subprocess.run(CLI + ["summary", "--json", str(run_file)],
                                     capture_output=True, text=True, timeout=120)
            assert snap.returncode == 0 and summary.returncode == 0, snap.stderr + summary.stderr
            seen.append((snap.stdout.split(), [json.loads(x) for x in summary.stdout.splitlines()]))
            writer.stdin.write("go\n")
            writer.stdin.flush()
        assert writer.wait(timeout=600) == 0, writer.stderr.read()[-3000:]
    finally:
        if writer.poll() is None:
            writer.kill()
            writer.wait()
    # 2nd snapshot: step 2000 of load step 0; 9th: step 8000, the 2nd periodic one of load step 1
    assert seen[0] == (["2", "0", "2000", "40"], [])
    assert seen[1][0] == ["9", "1", "8000", "40"]
    with RunReader(run_file) as run:
        final = run.load_steps()
    (row,) = seen[1][1]
    assert row["index"] == 0 and row["steps"] == 6000 and row["equilibrated"] is False
    assert row["p"] == final["p"][0] and row["e"] == final["e"][0]
    assert len(final["index"]) == 2 and np.all(final["equilibrated"] == 0)


# ---------------------------------------------------------------------------------- configs
def _is_sweep(path: Path) -> bool:
    return "base" in tomllib.loads(path.read_text())


SHIPPED = sorted(p for p in (ROOT / "runs").glob("*.toml") if not _is_sweep(p))
SWEEPS = sorted(p for p in (ROOT / "runs").glob("*.toml") if _is_sweep(p))


def test_every_shipped_config_is_found():
    assert {p.name for p in SHIPPED} >= {"quick.toml", "mu05.toml", "mu10.toml"}
    for script in (ROOT / "runs").glob("*.sh"):  # the scripts run shipped configs
        for name in re.findall(r"runs/(\w+\.toml)", script.read_text()):
            assert (ROOT / "runs" / name).is_file(), (script.name, name)


@pytest.mark.parametrize("path", SWEEPS, ids=[p.name for p in SWEEPS])
def test_shipped_sweep_files_validate(path):
    sweep = load_sweep(path)  # every run's config through the normal validation
    assert sweep.runs and all(r.config.system.n in (900, 9000) for r in sweep.runs)


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_config_loads_and_builds_its_model(path):
    cfg = config_mod.load(path)
    model = build_model(cfg, warn=lambda m: pytest.fail(f"{path.name}: {m}"))
    assert model.dt == pytest.approx(cfg.numerics.dt_safety * model.dt_limit)
    want = {"quick.toml": (900, 0.5), "mu05.toml": (9000, 0.5), "mu10.toml": (9000, 10.0)}
    if path.name in want:
        assert (cfg.system.n, cfg.physics.friction) == want[path.name]
        assert cfg.loading.P_star == config_mod.Config().loading.P_star  # the paper's program
