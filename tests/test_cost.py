"""The step cost model (engine/cost.py), the auto kernel rule that follows it, and the run-time
estimate built on it (protocol/estimate.py)."""

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from taichi_dem import config
from taichi_dem.engine import cost
from taichi_dem.protocol.estimate import estimate_run, load_step_steps
from taichi_dem.tools import bench
from taichi_dem.tools.bench_table import read_rows

TRUE = {("serial", 1): cost.StepCost(3e-5, 4e-9, 9e-9),
        ("persistent", 2): cost.StepCost(6e-5, 2e-9, 5e-9)}


def synthetic_rows(noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    rows = []
    for (kernel, threads), c in TRUE.items():
        for n in (250, 1000, 4000, 16000):
            for ppd in (1.0, 2.5):
                t = c.seconds(n, ppd * n) * (1 + noise * rng.normal())
                rows.append({"kernel": kernel, "threads": threads, "n": n,
                             "pairs_listed": int(ppd * n), "us_per_step": t * 1e6})
    return rows


def test_fit_recovers_the_coefficients():
    model = cost.fit(synthetic_rows(), "synthetic")
    for key, c in TRUE.items():
        got = model.costs[key]
        for name in ("overhead_s", "per_disc_s", "per_pair_s"):
            assert getattr(got, name) == pytest.approx(getattr(c, name), rel=1e-3), (key, name)


def test_fit_never_returns_negative_coefficients():
    rows = [{"kernel": "serial", "threads": 1, "n": n, "pairs_listed": 2 * n,
             "us_per_step": 1e-2 * n * (1 + 0.2 * (-1) ** n)} for n in (100, 101, 1000, 1001)]
    c = cost.fit(rows, "noisy").costs[("serial", 1)]
    assert min(c.overhead_s, c.per_disc_s, c.per_pair_s) >= 0
    with pytest.raises(ValueError, match="need at least 3"):
        cost.fit(rows[:2], "too few")


def test_load_round_trip_and_errors(tmp_path):
    assert cost.load(tmp_path / "missing.json") is cost.DEFAULT
    model = cost.fit(synthetic_rows(), "synthetic")
    path = tmp_path / "c.json"
    path.write_text(json.dumps(model.to_json()))
    assert cost.load(path) == model and model.fitted_n == (250, 16000)
    legacy = model.to_json()
    del legacy["fitted_n"]  # files written before the range was kept
    path.write_text(json.dumps(legacy))
    assert cost.load(path).fitted_n is None and cost.load(path).costs == model.costs
    path.write_text("{not json")
    with pytest.raises(ValueError, match="c.json: not JSON"):
        cost.load(path)
    path.write_text(json.dumps({"measured_on": "x", "costs": [{"kernel": "fast", "threads": 1,
                                "overhead_s": 0, "per_disc_s": 0, "per_pair_s": 0}]}))
    with pytest.raises(ValueError, match="kernel = 'fast'"):
        cost.load(path)


def test_step_cost_uses_the_largest_measured_thread_count():
    model = cost.CostModel(dict(TRUE), "synthetic")
    assert model.step_cost("persistent", 8) == (TRUE[("persistent", 2)], 2)
    assert model.step_cost("persistent", 1) is None
    assert model.step_cost("parallel", 2) is None


def _model(**costs):
    """A CostModel of (overhead, per disc, per pair) triples keyed kernel_threads."""
    return cost.CostModel({(k.rsplit("_", 1)[0], int(k.rsplit("_", 1)[1])): cost.StepCost(*c)
                           for k, c in costs.items()}, "synthetic")


def test_auto_rule_takes_another_kernel_only_at_the_margin():
    loose, dense = cost.PAIRS_PER_DISC["loose"], cost.PAIRS_PER_DISC["dense"]
    serial = (1e-5, 4e-8, 2e-8)

    def gain(c, n, ppd):  # the predicted speed-up over serial at ppd listed pairs per disc
        return cost.StepCost(*serial).seconds(n, ppd * n) / c.seconds(n, ppd * n)

    # persistent at half the serial cost per disc, a larger overhead: serial for small N, then
    # persistent from where it is AUTO_MARGIN times faster dense and no slower loose, never before
    m = _model(serial_1=serial, serial_2=serial, persistent_2=(2e-4, 2e-8, 1e-8))
    p = m.costs[("persistent", 2)]
    picks = {n: cost.auto_kernel(m, 2, n) for n in range(100, 60001, 100)}
    first = min(n for n, k in picks.items() if k == "persistent")
    assert all(k == "serial" for n, k in picks.items() if n < first)
    assert all(k == "persistent" for n, k in picks.items() if n >= first)
    assert gain(p, first, dense) >= cost.AUTO_MARGIN > gain(p, first - 100, dense)
    assert gain(p, first, loose) >= 1.0
    # AUTO_MARGIN times faster dense but slower loose (its pair loop cheaper, its discs dearer):
    # serial
    m = _model(serial_1=serial, serial_2=serial, persistent_2=(1e-5, 6.2e-8, 1e-9))
    p = m.costs[("persistent", 2)]
    assert gain(p, 9000, dense) > cost.AUTO_MARGIN and gain(p, 9000, loose) < 1.0
    assert cost.auto_kernel(m, 2, 9000) == "serial"
    # AUTO_MARGIN times faster dense, faster loose but by less than the margin: persistent
    m = _model(serial_1=serial, serial_2=serial, persistent_2=(1e-5, 4.4e-8, 4e-9))
    p = m.costs[("persistent", 2)]
    assert gain(p, 9000, dense) > cost.AUTO_MARGIN > gain(p, 9000, loose) > 1.0
    assert cost.auto_kernel(m, 2, 9000) == "persistent"
    # one thread: never the persistent kernel, whatever its fit says
    m1 = _model(serial_1=serial, persistent_1=(0.0, 1e-9, 1e-9))
    assert cost.auto_kernel(m1, 1, 10**6) == "serial"
    # 10 % faster is inside the scatter: serial
    m = _model(serial_1=serial, serial_2=serial, persistent_2=tuple(0.9 * c for c in serial))
    assert cost.auto_kernel(m, 2, 9000) == "serial"
    # the cheaper of two that both clear the margin; a thread count above the measured ones
    # uses the largest measured below it
    m = _model(serial_1=serial, serial_2=serial, persistent_2=tuple(0.5 * c for c in serial),
               parallel_2=tuple(0.3 * c for c in serial))
    assert cost.auto_kernel(m, 2, 9000) == "parallel" and cost.auto_kernel(m, 8, 9000) == "parallel"
    assert cost.auto_kernel(_model(parallel_2=(0, 1e-12, 0)), 2, 9000) == "serial"  # no serial fit
    # not below AUTO_MIN_N, nor below the smallest N fitted where that is larger
    floor = cost.AUTO_MIN_N
    assert cost.auto_kernel(m, 2, floor - 1) == "serial" and cost.auto_kernel(m, 2, floor) == "parallel"
    fast = cost.CostModel(m.costs, "synthetic", fitted_n=(2 * floor, 64000))
    assert cost.auto_kernel(fast, 2, 2 * floor - 1) == "serial"
    assert cost.auto_kernel(fast, 2, 2 * floor) == "parallel"
    assert cost.auto_kernel(fast, 2, 10**6) == "parallel"  # above it the linear fit holds


def test_the_floor_of_auto_is_where_whole_runs_gained():
    """AUTO_MIN_N sits between the committed whole runs of the Quick-start program that did not
    gain the margin on two threads (900 discs) and those that did (2000), run side by side
    with the same steps."""
    bench_dir = Path(__file__).parent.parent / "results" / "bench"

    def gain(n):
        walls = {}
        for run in ("serial-1", "persistent-2"):
            rows = read_rows([bench_dir / f"e2e-2026-12-22-3bb11ce-q{n}-{run}.jsonl"])
            assert len(rows) == 7  # the program's load steps
            walls[run] = (sum(r["wall_s"] for r in rows), [r["steps"] for r in rows])
        assert walls["serial-1"][1] == walls["persistent-2"][1]
        return walls["serial-1"][0] / walls["persistent-2"][0]
    assert gain(900) < cost.AUTO_MARGIN <= gain(2000)
    assert 900 < cost.AUTO_MIN_N <= 2000


def test_step_kernel_follows_the_calibration_file(tmp_path, monkeypatch):
    two = config.Config().replace(backend={"threads": 2}).backend
    assert cost.step_kernel(config.Backend(kernel="persistent", threads=2), 10) == "persistent"
    gpu = config.Config().replace(backend={"arch": "cuda"}).backend
    assert cost.step_kernel(gpu, 10) == "parallel"
    # a default (CPU) config on a GPU runtime (the engine tests under pytest --arch cuda)
    assert cost.step_kernel(two, 9000, live_arch="cuda") == "parallel"
    assert cost.step_kernel(config.Backend(kernel="serial"), 9000, live_arch="cuda") == "serial"
    assert cost.step_kernel(two, 9000, live_arch="cpu") == cost.step_kernel(two, 9000)
    # the shipped fit (the 2-vCPU development machine): serial at every N on one thread; on two,
    # serial below AUTO_MIN_N and persistent from there (measured: "Engine benchmark")
    monkeypatch.setenv("TAICHI_DEM_COST_FILE", str(tmp_path / "none.json"))
    for n in (10, 60, 250, 900, cost.AUTO_MIN_N - 1):
        assert cost.step_kernel(two, n) == "serial"
    for n in (cost.AUTO_MIN_N, 9000, 144000, 10**6):
        assert cost.step_kernel(two, n) == "persistent"
    for n in (10, 900, 9000, 10**6):
        assert cost.step_kernel(config.Config().backend, n) == "serial"
    # a machine whose calibration has the persistent kernel twice as fast on 2 threads
    path = tmp_path / "fast.json"
    fast = _model(serial_1=(3e-6, 4e-8, 2e-8), serial_2=(3e-6, 4e-8, 2e-8),
                  persistent_2=(3e-6, 2e-8, 1e-8))
    path.write_text(json.dumps(fast.to_json()))
    monkeypatch.setenv("TAICHI_DEM_COST_FILE", str(path))
    assert cost.step_kernel(two, 9000) == "persistent"
    assert cost.step_kernel(config.Config().backend, 9000) == "serial"  # one thread
    est = estimate_run(config.Config().replace(system={"n": 9000}, backend={"threads": 2}))
    assert est["kernel"] == "persistent" and "measured on synthetic" in est["message"]
    path.write_text("{broken")
    with pytest.raises(ValueError, match="fast.json: not JSON"):
        cost.step_kernel(two, 9000)


def test_estimate_sums_the_step_cost_over_the_load_steps():
    model = cost.CostModel(dict(TRUE), "synthetic")
    cfg = config.Config().replace(system={"n": 3000}, backend={"threads": 2, "kernel": "persistent"})
    est = estimate_run(cfg, cost_model=model)
    steps = load_step_steps(cfg)
    c = TRUE[("persistent", 2)]
    want = steps[0] * c.seconds(3000, 3000 * cost.PAIRS_PER_DISC["loose"]) + sum(
        s * c.seconds(3000, 3000 * cost.PAIRS_PER_DISC["dense"]) for s in steps[1:])
    assert est["seconds"] == pytest.approx(want, rel=1e-12)
    assert est["kernel"] == "persistent" and est["steps"] == pytest.approx(sum(steps))
    assert "persistent kernel, 2 CPU threads" in est["message"]
    assert "measured on synthetic" in est["message"]
    # a fixed speed still works (the sweep's --dry-run and older callers)
    fixed = estimate_run(cfg, particle_steps_per_s=1e7)
    assert fixed["seconds"] == pytest.approx(sum(steps) * 3000 / 1e7)
    # no cost for a GPU arch: said, not invented
    gpu = estimate_run(cfg.replace(backend={"arch": "cuda", "threads": 1, "kernel": "auto"}),
                       cost_model=model)
    assert math.isnan(gpu["seconds"]) and "no step cost measured for arch = 'cuda'" in gpu["message"]


def test_small_runs_are_not_promised_the_big_run_speed():
    """The issue's case: the estimate for N = 60 must not assume the per-disc speed of N = 9000:
    the fixed cost of a step weighs. The shipped fit against the start of real runs on the machine
    it was made on (committed rows of `bench --what estimate`, 2026-12-22): the serial kernel on
    one thread within 2x of the measured cost per step at every N, 60 discs included (the fit of
    the same machine without the N = 60 rows was 2.9-3.9x too fast there)."""
    small = estimate_run(config.Config().replace(system={"n": 60}), cost_model=cost.DEFAULT)
    big = estimate_run(config.Config().replace(system={"n": 9000}), cost_model=cost.DEFAULT)
    rate = lambda e, n: e["steps"] * n / e["seconds"]  # noqa: E731
    assert rate(small, 60) < rate(big, 9000)
    assert small["seconds"] >= small["steps"] * cost.DEFAULT.costs[("serial", 1)].overhead_s > 0
    path = Path(__file__).parent.parent / "results" / "bench" / "estimate-2026-12-22-c351de1.jsonl"
    runs = [r for r in read_rows([path]) if (r["kernel"], r["threads"]) == ("serial", 1)]
    assert sorted(r["n"] for r in runs) == [60, 100, 1000, 2000, 4000, 9000, 36000]
    for r in runs:
        model = cost.DEFAULT.costs[("serial", 1)].seconds(r["n"], r["pairs_per_disc"] * r["n"])
        assert 0.5 < r["us_per_step_measured"] * 1e-6 / model < 2.0, r["n"]


def test_calibrate_writes_a_model_the_estimate_reads(tmp_path, monkeypatch):
    monkeypatch.setattr(bench, "CALIBRATION_N", (60, 120))  # read when calibrate() runs
    path = tmp_path / "cost.json"
    args = argparse.Namespace(what="engine", threads=[1], kernel="serial", calibrate=str(path),
                              scene="dense", balance="adaptive",
                              arch="cpu", steps=20, relax=100, n=[9000], scaling=False, json=True)
    monkeypatch.setattr(bench, "scaled_steps", lambda n, steps, relax: (steps, relax))
    assert bench.bench_command(args) == 0
    model = cost.load(path)
    assert set(model.costs) == {("serial", 1)} and "CPUs" in model.measured_on
    est = estimate_run(config.Config().replace(system={"n": 120}), cost_model=model)
    assert est["seconds"] > 0


def test_auto_under_the_calibration_of_the_pair_loop_fix():
    """The calibration of the development machine at 24fd603 (committed rows, refitted): auto
    takes the persistent kernel on 2 threads from a few thousand discs (measured there against
    the serial kernel on one: 1.57 and 1.73x dense at 4000 and 16,000 discs, 1.03x at 64,000;
    1.01-1.29x loose), never on one thread, and the serial kernel at 250 and 1000 discs (the
    persistent kernel 0.74-1.08x measured)."""
    path = Path(__file__).parent.parent / "results" / "bench" / "calibrate-2026-12-22-24fd603.jsonl"
    rows = [r for r in read_rows([path]) if r["what"] == "engine"]
    assert len(rows) == 60
    model = cost.fit(rows, "refit")
    assert [cost.auto_kernel(model, 2, n) for n in (250, 1000, 4000, 9000, 16000, 64000)] == \
        ["serial", "serial"] + ["persistent"] * 4
    assert all(cost.auto_kernel(model, 1, n) == "serial" for n in (250, 9000, 64000))


def test_the_shipped_default_is_the_fit_of_the_committed_rows():
    """DEFAULT is `cost.fit` of the calibration rows in results/bench/, to its 3 digits."""
    path = Path(__file__).parent.parent / "results" / "bench" / "calibrate-2026-12-22-c351de1.jsonl"
    rows = [r for r in read_rows([path]) if r["what"] == "engine"]
    assert len(rows) == 72
    model = cost.fit(rows, "refit")
    assert model.fitted_n == cost.DEFAULT.fitted_n == (60, 64000)
    assert set(model.costs) == set(cost.DEFAULT.costs)
    for key, c in cost.DEFAULT.costs.items():
        for name in ("overhead_s", "per_disc_s", "per_pair_s"):
            assert getattr(c, name) == pytest.approx(getattr(model.costs[key], name), rel=5e-3), \
                (key, name)
