"""The step cost model (engine/cost.py), the auto kernel rule that follows it, and the run-time
estimate built on it (protocol/estimate.py)."""

import argparse
import json
import math

import numpy as np
import pytest

from taichi_dem import config
from taichi_dem.engine import cost
from taichi_dem.protocol.estimate import estimate_run, load_step_steps
from taichi_dem.tools import bench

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
    assert cost.load(path) == model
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


def test_auto_rule_follows_the_default_model():
    n0 = cost.PERSISTENT_MIN_N
    ppd = cost.PAIRS_PER_DISC["dense"]
    s, p = cost.DEFAULT.costs[("serial", 1)], cost.DEFAULT.costs[("persistent", 2)]
    assert p.seconds(n0, ppd * n0) <= s.seconds(n0, ppd * n0)
    assert p.seconds(n0 - 1, ppd * (n0 - 1)) > s.seconds(n0 - 1, ppd * (n0 - 1))
    two = config.Config().replace(backend={"threads": 2}).backend
    assert cost.step_kernel(two, n0 - 1) == "serial"
    assert cost.step_kernel(two, n0) == "persistent"
    assert cost.step_kernel(config.Config().backend, 10**6) == "serial"  # one thread
    gpu = config.Config().replace(backend={"arch": "cuda"}).backend
    assert cost.step_kernel(gpu, 10) == "parallel"


def test_estimate_sums_the_step_cost_over_the_load_steps():
    model = cost.CostModel(dict(TRUE), "synthetic")
    cfg = config.Config().replace(system={"n": 3000}, backend={"threads": 2})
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
    gpu = estimate_run(cfg.replace(backend={"arch": "cuda", "threads": 1}), cost_model=model)
    assert math.isnan(gpu["seconds"]) and "no step cost measured for arch = 'cuda'" in gpu["message"]


def test_small_runs_are_not_promised_the_big_run_speed():
    """The issue's case: the estimate for N = 60 must not assume the per-disc speed of N = 9000
    (the fixed per-step cost dominates)."""
    small = estimate_run(config.Config().replace(system={"n": 60}))
    big = estimate_run(config.Config().replace(system={"n": 9000}))
    rate = lambda e, n: e["steps"] * n / e["seconds"]  # noqa: E731
    assert rate(small, 60) < 0.2 * rate(big, 9000)


def test_calibrate_writes_a_model_the_estimate_reads(tmp_path, monkeypatch):
    monkeypatch.setattr(bench, "CALIBRATION_N", (60, 120))  # read when calibrate() runs
    path = tmp_path / "cost.json"
    args = argparse.Namespace(what="engine", threads=[1], kernel="serial", calibrate=str(path),
                              arch="cpu", steps=20, relax=100, n=[9000], scaling=False, json=True)
    monkeypatch.setattr(bench, "scaled_steps", lambda n, steps, relax: (steps, relax))
    assert bench.bench_command(args) == 0
    model = cost.load(path)
    assert set(model.costs) == {("serial", 1)} and "CPUs" in model.measured_on
    est = estimate_run(config.Config().replace(system={"n": 120}), cost_model=model)
    assert est["seconds"] > 0


def _pair(serial, persistent):
    return cost.CostModel({("serial", 1): cost.StepCost(*serial),
                           ("persistent", 2): cost.StepCost(*persistent)}, "synthetic")


def test_crossover_is_where_the_persistent_kernel_stays_no_dearer():
    # cheaper per disc, dearer overhead: from N = gap / slope on
    m = _pair((2e-6, 4e-8, 2e-8), (3e-5, 2e-8, 1e-8))
    n0 = cost.crossover(m, 1.0)
    s, p = m.costs[("serial", 1)], m.costs[("persistent", 2)]
    assert n0 == pytest.approx((3e-5 - 2e-6) / (6e-8 - 3e-8), rel=1e-12)
    assert p.seconds(2 * n0, 2 * n0) < s.seconds(2 * n0, 2 * n0)
    # dearer per disc, cheaper overhead (the fit of the 2-core development machine,
    # 2026-12-17): cheaper only for tiny N, so there is no N from which on it wins
    m = _pair((3.27e-6, 3.88e-8, 2.06e-8), (3.20e-6, 7.04e-8, 1.02e-8))
    assert cost.crossover(m, 1.0) == math.inf and cost.crossover(m, 2.5) == math.inf
    # the same cost per disc and a cheaper overhead: from N = 0
    assert cost.crossover(_pair((2e-6, 4e-8, 2e-8), (1e-6, 4e-8, 2e-8)), 1.0) == 0.0
