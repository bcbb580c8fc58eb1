"""The persistent kernel's guard (engine/persistent.py) and the honest arch (engine/backend.py).

The session's Taichi runtime has one CPU thread, so a team of two members is exactly the
deadlock the guard exists for: both members land in the one task of the one worker thread, and
the first waits for a second that can only start after it. The guard must refuse the team
(static check), catch it in the self-test, and, if it got past both, leave the run through the
watchdog and continue bitwise with the serial kernel.
"""

import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from taichi_dem import config
from taichi_dem.engine import backend, persistent
from taichi_dem.engine.controller import rate_cap
from taichi_dem.engine.simulation import Simulation

R = config.Config().physics.radius


def dense(n=120, seed=3):
    """A jittered square lattice at packing fraction 0.6 with random velocities and spins."""
    rng = np.random.default_rng(seed)
    side = math.sqrt(n * math.pi * R**2 / 0.6)
    k = int(math.ceil(math.sqrt(n)))
    g = (np.stack(np.meshgrid(np.arange(k), np.arange(k)), -1).reshape(-1, 2)[:n] + 0.5) * side / k
    box = np.array([side, side])
    return (np.mod(g + rng.normal(0, 0.1 * R, (n, 2)), box), box, rng.normal(0, 3e-4, (n, 2)),
            rng.normal(0, 1e4, n))


def run_with(kernel, threads, steps=500, warn=lambda *a: None, spin_limit=None):
    cfg = config.Config().replace(backend={"kernel": kernel, "threads": threads},
                                  numerics={"chunk": 100, "sort_every": 2})
    sim = Simulation(cfg, *dense(), warn=warn)
    if spin_limit is not None:
        sim.team.spin_limit[None] = spin_limit
    p_ext = 0.1 * sim.model.pressure_scale
    sim.set_servo(p_ext, rate_cap(p_ext, sim.model.mass, cfg.controller.max_inertial_number))
    sim.run(steps)
    return sim


def test_static_conditions_on_this_runtime():
    assert persistent.static_problem(1) is None  # the session runtime: CPU, 1 thread
    msg = persistent.static_problem(2)
    assert "1 CPU threads" in msg and "backend.threads = 2" in msg
    assert persistent.problem(2) == msg  # the self-test is not even tried


def test_a_team_of_one_is_not_pinned():
    """It runs on the calling thread (measured), so there is no pool thread to pin and no
    warning that the team runs unpinned."""
    assert persistent.problem(1) is None
    assert persistent.unpinned(1) is None
    assert persistent.team_key(1) not in persistent.pinned


def test_self_test_passes_for_a_team_that_can_meet():
    assert persistent.Team(1, persistent.TEST_SPINS).self_test() is None


def test_self_test_catches_the_deadlock_within_its_watchdog():
    team = persistent.Team(2, 1 << 16)  # two members, one worker thread: would wait forever
    t0 = time.perf_counter()
    msg = team.self_test(rounds=10)
    assert time.perf_counter() - t0 < 30
    assert msg is not None and "did not all run at once" in msg and "65536 spins" in msg
    assert team.aborted()


def test_a_team_that_fails_its_self_test_falls_back_to_serial(monkeypatch):
    monkeypatch.setattr(persistent, "static_problem", lambda threads: None)
    monkeypatch.setattr(persistent, "TEST_SPINS", 1 << 16)
    monkeypatch.setattr(persistent, "_self_tests", {})
    warnings = []
    cfg = config.Config().replace(backend={"kernel": "persistent", "threads": 2})
    sim = Simulation(cfg, *dense(), warn=warnings.append)
    assert sim.kernel == "serial"
    assert len(warnings) == 1 and "persistent kernel cannot run here" in warnings[0]
    assert "did not all run at once" in warnings[0]


def test_a_team_that_runs_unpinned_is_warned_about(monkeypatch):
    monkeypatch.setattr(persistent, "problem", lambda threads: None)  # past guards 1 and 2
    monkeypatch.setattr(persistent, "unpinned", lambda threads: "the drill could not tell")
    warnings = []
    cfg = config.Config().replace(backend={"kernel": "persistent", "threads": 2},
                                  numerics={"chunk": 100, "sort_every": 2})
    sim = Simulation(cfg, *dense(), warn=warnings.append)  # built, not run: one worker here
    assert sim.kernel == "persistent"
    assert warnings == ["warning: the persistent kernel's threads run unpinned (slower, the same "
                        "results): the drill could not tell"]


def test_the_watchdog_leaves_the_team_and_continues_bitwise(monkeypatch):
    reference = run_with("serial", 1)
    monkeypatch.setattr(persistent, "problem", lambda threads: None)  # past guards 1 and 2
    warnings = []
    sim = run_with("persistent", 2, warn=warnings.append, spin_limit=1 << 16)
    assert sim.kernel == "serial"  # left the team in the first chunk
    assert len(warnings) == 1 and "timed out" in warnings[0] and "from step 0" in warnings[0]
    a, b = sim.state(), reference.state()
    for key in ("position", "velocity", "angular_velocity", "box", "rate", "history_pairs",
                "history_displacement"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert sim.step == reference.step == 500
    assert np.array_equal(sim.stress_tensor(), reference.stress_tensor())


def test_persistent_needs_the_cpu():
    with pytest.raises(config.ConfigError, match="persistent kernel runs on the CPU only"):
        config.Config().replace(backend={"kernel": "persistent", "arch": "cuda"})


_ARCH_SCRIPT = r"""
import sys
from taichi_dem.engine import backend
try:
    backend.init("cuda", 1, "f64")
except backend.ArchUnavailable as exc:
    print("REFUSED", backend.current(), exc)
else:
    print("CUDA", backend.current())
"""


def _cuda_here() -> bool:
    return any(os.path.exists(p) for p in ("/dev/nvidiactl", "/proc/driver/nvidia/version"))


@pytest.mark.skipif(_cuda_here(), reason="this machine has a CUDA driver")
def test_cuda_without_a_device_is_an_error():
    res = subprocess.run([sys.executable, "-c", _ARCH_SCRIPT], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "REFUSED None" in res.stdout  # and Taichi is left uninitialised
    assert "backend.arch = 'cuda'" in res.stdout and "would run on the CPU" in res.stdout


@pytest.mark.skipif(_cuda_here(), reason="this machine has a CUDA driver")
def test_run_with_arch_cuda_stops_before_anything_is_written(tmp_path):
    cfgfile = tmp_path / "tiny.toml"
    cfgfile.write_text("[system]\nn = 20\n")
    out = tmp_path / "out"
    res = subprocess.run([sys.executable, "-m", "taichi_dem.cli", "run", str(cfgfile), "--out",
                          str(out), "--arch", "cuda", "--quiet"], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 2
    assert "error: backend.arch = 'cuda'" in res.stderr
    assert not out.exists() or list(out.iterdir()) == []  # no run file, no log


INJECT_STEPS = 600
INJECT_CFG = config.Config().replace(backend={"kernel": "serial", "threads": 1},
                                     numerics={"chunk": 10_000, "sort_every": 1000})


def injected_run(kernel, inject=0, warn=lambda *a: None):
    """INJECT_STEPS steps of the dense scene under the servo with ``kernel`` in one chunk (the
    rebuilds after the first inside the kernel calls), its team aborting where ``inject`` says
    (Team.abort_in_rebuild; 0: nowhere)."""
    sim = Simulation(INJECT_CFG.replace(backend={"kernel": kernel}), *dense(), warn=warn)
    if inject:
        sim.team.abort_in_rebuild = inject
    p_ext = 0.1 * sim.model.pressure_scale
    sim.set_servo(p_ext, rate_cap(p_ext, sim.model.mass, INJECT_CFG.controller.max_inertial_number))
    assert sim.run(INJECT_STEPS) == INJECT_STEPS
    return sim


def assert_same_end(sim, reference):
    """The two runs ended bitwise in the same state, step, stress and rebuild count."""
    a, b = sim.state(), reference.state()
    for key in ("position", "velocity", "angular_velocity", "box", "rate", "history_pairs",
                "history_displacement"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert sim.step == reference.step == INJECT_STEPS
    assert sim.nl.rebuilds == reference.nl.rebuilds
    assert np.array_equal(sim.stress_tensor(), reference.stress_tensor())


@pytest.fixture(scope="module")
def serial_reference():
    return injected_run("serial")


def test_a_rebuild_inside_the_team_is_a_restore_point_the_fallback_keeps(serial_reference):
    """The team rebuilds the list inside its call (as the serial kernel does) and keeps a new
    restore point after it: a watchdog firing after such a rebuild (injected right after the
    first one) restores that point, not the chunk start, and the serial kernel continues bitwise
    as if the team had never stopped, counting the steps and the rebuild done before it."""
    warnings = []
    clean = injected_run("persistent", warn=warnings.append)
    assert clean.kernel == "persistent" and not warnings
    assert clean.nl.rebuilds == serial_reference.nl.rebuilds >= 3  # all but the first inside
    sim = injected_run("persistent", 7, warnings.append)
    assert sim.kernel == "serial" and len(warnings) == 1 and "timed out" in warnings[0]
    restored_at = int(warnings[0].split("continuing from step ")[1].split()[0])
    assert 0 < restored_at < INJECT_STEPS  # the point after the rebuild, not the chunk start
    for other in (clean, sim):
        assert_same_end(other, serial_reference)


@pytest.mark.parametrize("phase", [1, 3, 5, 6])
def test_a_team_cut_short_inside_a_rebuild_gets_the_previous_list_back(serial_reference, phase):
    """A watchdog firing at a barrier inside the team's rebuild (after phase 1: the previous
    list copied; 3: the partners counted; 5: the pairs rewritten; 6: the history moved and the
    j-list rebuilt, NeighborList.rebuild_team) leaves a half-built list: the fallback puts the
    list of the restore point back (NeighborList.restore_previous) and the serial kernel ends
    bitwise where the serial kernel alone does, with the same rebuilds."""
    warnings = []
    sim = injected_run("persistent", phase, warnings.append)
    assert sim.kernel == "serial" and len(warnings) == 1 and "timed out" in warnings[0]
    assert "continuing from step 0 " in warnings[0]  # the chunk start: no rebuild completed
    assert serial_reference.nl.rebuilds >= 2  # a rebuild inside the call to be cut short in
    assert_same_end(sim, serial_reference)
    assert int(sim.nl.building[None]) == 0


_REINIT_SCRIPT = r"""
import json, os
from taichi_dem.engine import backend, persistent
seen = []
for threads in (2, 1, 2):  # the second team of 2 runs on a new runtime's new pool threads
    backend.init("cpu", threads, "f64")
    assert persistent.problem(threads) is None
    if threads == 2:
        pin = persistent.pinned[persistent.team_key(2)]
        alive = set(int(t) for t in os.listdir("/proc/self/task"))
        seen.append({"tids": pin["tids"], "alive": sorted(alive & set(pin["tids"])),
                     "affinity": [sorted(os.sched_getaffinity(t)) for t in pin["tids"]
                                  if t in alive], "cpus": pin["cpus"]})
print(json.dumps(seen))
"""


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs 2 CPUs for a 2-thread team")
def test_a_runtime_started_again_gets_its_team_tested_and_pinned_again():
    """backend.init with the same settings after another starts a new runtime with new pool
    threads: their team is self-tested and pinned again (the cache is keyed by the runtime's
    generation), not run unpinned on the old runtime's record."""
    res = subprocess.run([sys.executable, "-c", _REINIT_SCRIPT], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    first, again = json.loads(res.stdout.strip().splitlines()[-1])
    assert set(first["tids"]).isdisjoint(again["tids"])  # new threads, pinned anew
    assert again["alive"] == sorted(again["tids"])  # the pinned threads are the live ones
    assert again["affinity"] == [[c] for c in again["cpus"]]
