"""``taichi-dem study --quick``: the table, JSON and plots of the speed-versus-error study."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from taichi_dem.tools import study


def test_tv_distance():
    assert study.tv_distance({3: 0.5, 4: 0.5}, {3: 0.5, 4: 0.5}) == 0.0
    assert study.tv_distance({3: 1.0}, {4: 1.0}) == 1.0
    assert study.tv_distance({3: 0.6, 4: 0.4}, {3: 0.4, 5: 0.6}) == pytest.approx(0.6)


def test_settings_vary_one_knob_at_a_time():
    specs = study.settings(900, quick=False)
    names = [s["name"] for s in specs]
    assert len(names) == len(set(names))
    for s in specs:
        if s["role"] == "knob":
            assert sum(len(v) for v in s["over"].values()) == 1  # one knob away from the defaults
    assert {s["mu"] for s in specs} == {0.5, 10.0}
    assert sum(s["role"] == "reference" for s in specs) == 2


KNOBS_RUN = ("precision",)


def test_quick_settings_cover_every_knob_and_bad_knobs_are_refused(tmp_path):
    specs = study.settings(100, True)
    assert {s["knob"] for s in specs} == set(study.KNOBS) | {"reference", "default", "seed"}
    some = study.settings(100, True, ["gain"])
    assert {s["knob"] for s in some} == {"gain", "reference", "default", "seed"}
    out = tmp_path / "study"
    proc = subprocess.run([sys.executable, "-m", "taichi_dem.cli", "study", "--quick", "--out",
                           str(out), "--knobs", "gain", "dt"], capture_output=True, text=True)
    assert proc.returncode == 2 and "unknown knob(s) dt" in proc.stderr and "dt_safety" in proc.stderr
    assert not out.exists()


def test_study_quick(tmp_path):
    out = tmp_path / "study"
    # one knob (the precision: another compiled engine) keeps it short: every knob's row is
    # checked cheaply in test_quick_settings_cover_every_knob
    proc = subprocess.run([sys.executable, "-m", "taichi_dem.cli", "study", "--quick", "--out",
                           str(out), "--knobs", *KNOBS_RUN], capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-3000:]
    assert "study wall time" in proc.stdout and "defaults justified" in proc.stdout
    with open(out / "study.csv") as f:
        rows = list(csv.DictReader(f))
    cols = set(rows[0])
    need = {"name", "knob", "value", "mu", "wall_s", "total_steps", "particle_steps_per_s",
            "err_e", "err_z", "err_c", "err_p", "tv_Pc", "noise_e", "noise_z", "rel_e", "rel_z",
            "micro_restitution_err", "micro_delta0_err", "micro_energy_drift_per_s"}
    assert need <= cols
    knobs = {r["knob"] for r in rows}
    assert knobs == set(KNOBS_RUN) | {"reference", "default", "seed"}
    assert all(r["ok"] == "1" for r in rows)
    assert all(float(r["total_steps"]) > 0 and float(r["particle_steps_per_s"]) > 0 for r in rows)
    data = json.loads((out / "study.json").read_text())
    # the error columns, recomputed from the per-load-step values of each run: max over the load
    # steps of |X - X_ref| (|p - p_ref| / p_ext) and of |X(seed 2) - X(default)| for the noise
    per = data["per_load_step"]
    ref = per["mu0.5/reference"]
    seed = per["mu0.5/default_seed2"]
    dflt = per["mu0.5/default"]

    def err(a, b, q):
        d = np.abs(np.subtract(a[q], b[q]))
        return np.max(d / np.asarray(b["p_ext"]) if q == "p" else d)

    for r in rows:
        for q in ("e", "z", "p"):
            assert float(r[f"err_{q}"]) == pytest.approx(err(per[r["name"]], ref, q), rel=1e-5,
                                                         abs=1e-12), (r["name"], q)
            assert float(r[f"noise_{q}"]) == pytest.approx(err(seed, dflt, q), rel=1e-5), q
    assert len({r["err_e"] for r in rows}) > 2  # the settings really differ
    # the two-disc restitution at the default step: 0.1 to 2 % off the analytic coefficient
    # (tests/test_engine.py measures the same bound); the adhesive overlap settles exactly
    micro = next(r for r in rows if r["role"] == "default")
    assert 1e-3 < float(micro["micro_restitution_err"]) < 0.02
    assert float(micro["micro_delta0_err"]) < 1e-9
    assert len(data["rows"]) == len(rows) and data["meta"]["quick"] is True
    assert data["micro"] and all("restitution_err" in m for m in data["micro"])
    for png in ("pareto_mu0.5.png", "micro.png"):
        assert (out / png).stat().st_size > 10_000
