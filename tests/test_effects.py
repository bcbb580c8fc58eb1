"""One-key changes in units of the seed scatter (tools/effects.py) on synthetic ensembles: the
standardised difference against numpy, the reference group is the base reading whichever way the
groups sort, only one-key changes are listed, and the CLI prints them from a sweep directory."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from taichi_dem import cli
from taichi_dem.tools import effects as eff
from taichi_dem.tools import ensemble as ens

BASE = {"physics.friction": 0.5, "physics.min_separation_rule": "shift", "system.seed": 1}


def _runs(rng):
    """Three seeds of each of: default (shift) and cap at mu = 0.5, default at mu = 10. The cap
    reading raises e by 0.05 at every load step; friction lowers z by 0.3."""
    runs = []
    for mu, rule, de, dz in ((0.5, "shift", 0.0, 0.0), (0.5, "cap", 0.05, 0.0), (10.0, "shift", 0.0, -0.3)):
        for s in (1, 2, 3):
            e = np.array([1.0, 0.8]) + de + rng.normal(0, 0.01, 2)
            z = np.array([3.9, 4.1]) + dz + rng.normal(0, 0.02, 2)
            table = {"index": np.arange(2.0), "p_ext": np.array([1e-3, 2e-3]),
                     "P_star": np.array([0.5, 1.0]), "e": e, "z": z}
            cfg = {**BASE, "physics.friction": mu, "physics.min_separation_rule": rule, "system.seed": s}
            runs.append(ens.RunData(f"{rule}_{mu}_{s}", cfg, table, dict(BASE)))
    return runs


def test_effect_is_the_standardised_difference():
    a, b = np.array([1.0, 1.2, 0.9]), np.array([1.5, 1.4, 1.8, 1.6])
    got = eff.effect(ens.describe(a), ens.describe(b))
    s = math.sqrt((a.var(ddof=1) + b.var(ddof=1)) / 2)
    assert got.diff == pytest.approx(b.mean() - a.mean(), rel=1e-14)
    assert got.scatter == pytest.approx(s, rel=1e-14)
    assert got.d == pytest.approx((b.mean() - a.mean()) / s, rel=1e-13)
    assert got.flagged  # as Welch says
    assert math.isnan(eff.effect(ens.describe([1.0]), ens.describe(b)).d)  # one seed: no scatter
    flat = ens.describe([2.0, 2.0])
    assert math.isnan(eff.effect(flat, flat).d)


def test_changes_use_the_base_reading_as_reference():
    changes = eff.changes(ens.group_runs(_runs(np.random.default_rng(1))), BASE)
    # cap at mu = 10 is missing, so: friction at shift, and the rule at mu = 0.5 (not cap vs mu 10)
    assert [(c.key, c.a.keys[c.key], c.b.keys[c.key]) for c in changes] == [
        ("physics.friction", 0.5, 10.0), ("physics.min_separation_rule", "shift", "cap")]
    fr, cap = changes
    assert all(e["z"].d < -5 and e["z"].flagged for _, e in fr.steps)  # 0.3 against ~0.02
    assert all(e["e"].d > 3 and e["e"].flagged for _, e in cap.steps)  # 0.05 against ~0.01
    assert cap.label(BASE) == 'min_separation_rule: "shift" → "cap"'  # friction at its base
    assert fr.label({}) == 'friction: 0.5 → 10.0 (min_separation_rule="shift")'
    assert [s.index for s, _ in cap.steps] == [0, 1]
    assert math.isnan(cap.steps[0][1]["tail_alpha"].d)  # not in the table: nan, not an error


def test_effects_cli_from_a_sweep_directory(tmp_path, capsys):
    runs = _runs(np.random.default_rng(2))
    base = {"physics": {"friction": 0.5, "min_separation_rule": "shift"}, "system": {"seed": 1}}
    entries = [{"name": r.name, "overrides": {k: r.config[k] for k in
                                              ("physics.friction", "physics.min_separation_rule", "system.seed")}}
               for r in runs]
    (tmp_path / "manifest.json").write_text(json.dumps({"base_config": base, "runs": entries}))
    lines = ["run,index,p_ext,P_star,e,z"]
    lines += [f"{r.name},{i}," + ",".join(repr(float(r.table[k][i])) for k in ("p_ext", "P_star", "e", "z"))
              for r in runs for i in range(2)]
    (tmp_path / "sweep.csv").write_text("\n".join(lines) + "\n")
    assert cli.main(["ensemble", str(tmp_path), "--effects", "--markdown"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("### Effects in units of the seed scatter")
    assert '| min_separation_rule: "shift" → "cap" | 3/3 |' in out
    assert "(2/2)" in out  # the flagged load steps
    want = eff.effects_text(ens.group_runs(ens.load_runs(tmp_path)), ens.load_runs(tmp_path)[0].base,
                            markdown=True)
    assert out == want
    assert ": d per load step" not in out  # the summary only
    assert cli.main(["ensemble", str(tmp_path), "--effects", "--steps"]) == 0
    steps = capsys.readouterr().out
    assert 'min_separation_rule: "shift" → "cap": d per load step' in steps
    with pytest.raises(SystemExit):
        cli.main(["ensemble", str(tmp_path), "--effects", "--trends"])
    assert cli.main(["ensemble", str(tmp_path), "--steps"]) == 2
    assert "--steps goes with --effects" in capsys.readouterr().err


def test_no_one_key_change_is_said():
    runs = [r for r in _runs(np.random.default_rng(3)) if r.config["physics.friction"] == 0.5
            and r.config["physics.min_separation_rule"] == "shift"]
    assert "no two groups differ in exactly one key" in eff.effects_text(ens.group_runs(runs), BASE)
