"""Ensemble statistics (tools/ensemble.py) against numpy and scipy on synthetic tables: means,
standard deviations, Student-t intervals, Welch differences, grouping and the tables."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import stats as sps

from taichi_dem.tools import ensemble as ens


@pytest.mark.parametrize("n", [2, 3, 7, 30])
def test_describe_against_scipy(n):
    rng = np.random.default_rng(n)
    v = rng.normal(4.0, 0.3, n)
    s = ens.describe(np.concatenate([v, [np.nan, np.inf]]))  # non-finite values are not counted
    lo, hi = sps.t.interval(0.95, n - 1, loc=v.mean(), scale=sps.sem(v))
    assert s.n == n
    assert s.mean == pytest.approx(np.mean(v), rel=1e-14)
    assert s.std == pytest.approx(np.std(v, ddof=1), rel=1e-13)
    assert s.ci95 == pytest.approx((hi - lo) / 2, rel=1e-12)


def test_describe_small_samples():
    one = ens.describe([2.5])
    assert (one.mean, one.n) == (2.5, 1) and math.isnan(one.std) and math.isnan(one.ci95)
    none = ens.describe([np.nan])
    assert none.n == 0 and math.isnan(none.mean)


@pytest.mark.parametrize("na, nb, shift", [(2, 2, 0.0), (3, 5, 0.5), (10, 4, 2.0), (20, 20, 0.05)])
def test_welch_against_scipy(na, nb, shift):
    rng = np.random.default_rng(na * 100 + nb)
    a, b = rng.normal(1.0, 0.2, na), rng.normal(1.0 + shift, 0.6, nb)
    d = ens.welch(ens.describe(a), ens.describe(b))
    res = sps.ttest_ind(b, a, equal_var=False)
    lo, hi = res.confidence_interval(0.95)
    assert d.diff == pytest.approx(b.mean() - a.mean(), rel=1e-12)
    assert d.df == pytest.approx(res.df, rel=1e-12)
    assert d.ci95 == pytest.approx((hi - lo) / 2, rel=1e-10)
    assert d.flagged == bool(res.pvalue < 0.05)


def test_welch_degenerate():
    flat = ens.describe([1.0, 1.0, 1.0])
    assert ens.welch(flat, ens.describe([2.0, 2.0])).flagged
    assert not ens.welch(flat, flat).flagged
    assert math.isnan(ens.welch(ens.describe([1.0]), flat).ci95)


def _run(name, mu, seed, e, z, render=False, P=(0.5, 1.0), cells=True):
    """A synthetic run: flattened config and load-step columns (as sweep.csv holds them: the
    table and, with ``cells``, the cell quantities)."""
    k = len(e)
    table = {"index": np.arange(k, dtype=float), "p_ext": np.array(P[:k]) * 3.3e-3,
             "P_star": np.array(P[:k]), "e": np.array(e, float), "z": np.array(z, float),
             "z_without_rattlers": np.array(z, float) + 0.01}
    if cells:
        zz = np.array(z, float)
        table.update(c_mean=2 * zz / (zz - 2), triangle_fraction=np.full(k, 0.5),
                     tail_alpha=1.5 + zz)
    cfg = {"physics.friction": mu, "system.seed": seed, "output.render": render,
           "backend.threads": 1, "physics.min_separation_rule": "shift"}
    return ens.RunData(name, cfg, table)


RUNS = [_run("a1", 0.5, 1, [1.0, 0.8], [3.9, 4.1], render=True), _run("a2", 0.5, 2, [1.1, 0.7], [3.8, 4.2]),
        _run("a3", 0.5, 3, [0.9, 0.9], [4.0, 4.0], cells=False),
        _run("b1", 10.0, 1, [1.3, 1.0], [3.6, 3.9]), _run("b2", 10.0, 2, [1.2, 1.1], [3.7, 3.8])]


def _cells_stub(step, order, area, ba, preferred):
    """What the cell quantities read of a LoadStepCells (tests/test_sweep.py uses real ones)."""
    bins = {lab: {"area_tensor": ba + 0.01 * k} for k, lab in enumerate(("3", "4", "5", "6", "7-9", ">=10"))}
    return SimpleNamespace(load_step=step, order=np.array(order), area=np.array(area, float),
                           z=4.0, c_mean=4.0, aspect_ratio_mean=ba, aspect_ratio_mean_c5=ba - 0.1,
                           ba_by_order=bins, tail={"alpha": 2.1, "xmin": 1.5, "n_tail": 40,
                                                   "preferred": preferred})


def test_cell_columns_from_the_cells_of_each_load_step():
    cells = [_cells_stub(0, [3, 3, 3, 4, 12], [1, 1, 1, 2, 5], 0.8, "power_law"),
             _cells_stub(2, [3, 4], [1, 3], 0.9, "exponential")]  # load step 1 not analysed
    cols = ens.cell_columns(cells, 3)
    assert set(cols) == {q.name for q in ens.QUANTITIES if q.cell is not None}
    np.testing.assert_array_equal(cols["triangle_fraction"], [0.6, np.nan, 0.5])
    np.testing.assert_array_equal(cols["large_cell_area"], [0.5, np.nan, 0.0])
    np.testing.assert_array_equal(cols["c_eq2"], [4.0, np.nan, 4.0])  # 2 z / (z - 2) at z = 4
    np.testing.assert_allclose(cols["ba_7_9"], [0.84, np.nan, 0.94])
    np.testing.assert_array_equal(cols["tail_prefers_power_law"], [1.0, np.nan, 0.0])
    np.testing.assert_array_equal(cols["tail_prefers_exponential"], [0.0, np.nan, 1.0])


def test_load_runs_reads_manifest_and_csv_of_several_directories(tmp_path):
    """Only manifest.json and sweep.csv are read (the committed results hold nothing else)."""
    for d, rule in (("paper", "shift"), ("cap", "cap")):
        root = tmp_path / d
        root.mkdir()
        base = {"physics": {"friction": 0.5, "min_separation_rule": "shift"}, "system": {"seed": 1}}
        runs = [{"name": f"seed={s}", "overrides": {"system.seed": s, "physics.min_separation_rule": rule}}
                for s in (1, 2, 3)]
        (root / "manifest.json").write_text(json.dumps({"base_config": base, "runs": runs}))
        lines = ["run,system.seed,index,p_ext,e,static,tail_prefers_power_law,rule_text"]
        lines += [f"seed={s},{s},{i},{0.01 * (i + 1)},{1.0 - 0.1 * i + 0.01 * s},true,,shift"
                  for s in (1, 2) for i in range(2)]  # seed=3: no row yet
        (root / "sweep.csv").write_text("\n".join(lines) + "\n")
    runs = ens.load_runs([tmp_path / "paper", tmp_path / "cap"])
    assert [r.name for r in runs] == ["paper/seed=1", "paper/seed=2", "cap/seed=1", "cap/seed=2"]
    assert runs[2].config["physics.min_separation_rule"] == "cap" and runs[2].config["physics.friction"] == 0.5
    np.testing.assert_array_equal(runs[1].table["e"], [1.02, 0.92])
    assert runs[0].table["static"].tolist() == [1.0, 1.0]
    assert np.isnan(runs[0].table["tail_prefers_power_law"]).all()
    assert np.isnan(runs[0].table["rule_text"]).all()  # text: not a quantity
    groups = ens.group_runs(runs)
    assert [g.label for g in groups] == ["min_separation_rule=cap", "min_separation_rule=shift"]
    assert [r.name for r in ens.load_runs(tmp_path / "paper")] == ["seed=1", "seed=2"]
    with pytest.raises(FileNotFoundError, match="has no manifest.json"):
        ens.load_runs(tmp_path)


def test_a_missing_marker_is_not_a_value():
    run = ens.RunData("r", {}, {"static": np.array([1.0, -1.0, 0.0])})
    got = [run.value(ens.BY_NAME["static"], i) for i in range(3)]
    assert got[0] == 1.0 and np.isnan(got[1]) and got[2] == 0.0
    assert ens.describe(got).mean == 0.5  # the share static among the load steps tested


def test_compared_pairs_differ_in_one_key():
    runs = [ens.RunData(f"{mu}_{rule}_{s}", {"physics.friction": mu, "physics.min_separation_rule": rule,
                                             "system.seed": s}, {})
            for mu in (0.5, 10.0) for rule in ("cap", "shift") for s in (1, 2)]
    groups = ens.group_runs(runs)
    pairs = [(a.label, b.label) for a, b in ens.compared(groups)]
    assert len(groups) == 4 and len(pairs) == 4  # not the two pairs that change both keys
    assert all(sum(x != y for x, y in zip(a.split("_"), b.split("_"))) == 1 for a, b in pairs)
    assert len(ens.compared(groups, by=["physics.friction", "physics.min_separation_rule"])) == 6


def test_groups_ignore_seed_and_output_keys():
    groups = ens.group_runs(RUNS)
    assert [g.label for g in groups] == ["friction=0.5", "friction=10"]
    assert [[r.name for r in g.runs] for g in groups] == [["a1", "a2", "a3"], ["b1", "b2"]]
    assert [g.label for g in ens.group_runs(RUNS, by=["system.seed"])] == ["seed=1", "seed=2", "seed=3"]
    with pytest.raises(ValueError, match="not config keys"):
        ens.group_runs(RUNS, by=["physics.fricton"])
    assert ens.group_runs(RUNS[:3])[0].label == "all"


def test_group_stats_and_differences():
    ga, gb = ens.group_runs(RUNS)
    steps = ens.group_stats(ga)
    assert [(s.index, s.P_star, s.runs) for s in steps] == [(0, 0.5, 3), (1, 1.0, 3)]
    for k, s in enumerate(steps):
        e = [r.table["e"][k] for r in ga.runs]
        assert s.stats["e"] == ens.describe(e)
        z = [r.table["z"][k] for r in ga.runs[:2]]  # a3 has no cell columns: 2 values
        assert s.stats["c_mean"].n == 2
        assert s.stats["c_mean"].mean == pytest.approx(np.mean([2 * x / (x - 2) for x in z]))
        assert s.stats["triangle_fraction"].mean == 0.5
        assert s.stats["tail_alpha"].mean == pytest.approx(1.5 + np.mean(z))
    diffs = ens.differences(steps, ens.group_stats(gb))
    for (s, d), k in zip(diffs, (0, 1)):
        a = [r.table["e"][k] for r in ga.runs]
        b = [r.table["e"][k] for r in gb.runs]
        res = sps.ttest_ind(b, a, equal_var=False)
        assert d["e"].diff == pytest.approx(np.mean(b) - np.mean(a))
        assert d["e"].flagged == bool(res.pvalue < 0.05)
    bad = ens.Group("mixed", {}, [RUNS[0], _run("x", 0.5, 9, [1.0], [4.0], P=(0.7,))])
    with pytest.raises(ValueError, match="load step 1 has p_ext"):
        ens.group_stats(bad)


def test_tables_and_json_are_deterministic():
    groups = ens.group_runs(RUNS)
    md = ens.tables(groups, markdown=True)
    assert md == ens.tables(ens.group_runs(list(RUNS)), markdown=True)
    lines = md.splitlines()
    assert lines[0] == ("### friction=0.5, void ratio and coordination (Figs. 2-4): mean ± 95 % CI "
                        "over 3 runs (a1, a2, a3)")
    packing = [q.label for q in ens.QUANTITIES if q.section == "packing"]
    assert lines[2] == "| step | P* | runs | " + " | ".join(packing) + " |"
    e = ens.describe([1.0, 1.1, 0.9])
    assert lines[4].startswith(f"| 1 | 0.5 | 3 | {e.mean:.4g} ± {e.ci95:.2g} |")
    assert "| – (n=0) |" in lines[4]  # e_union: in no run
    cells = md.split("### friction=0.5, cell order")[1].splitlines()
    assert "(n=2)" in cells[4]  # the cell quantities of the run without cells are left out
    assert md.count("### friction=0.5, ") == len(ens.SECTIONS)
    assert "### friction=10 − friction=0.5, void ratio and coordination (Figs. 2-4): difference ± Welch 95 % CI" in md
    text = ens.tables(groups)
    assert "|" not in text and "friction=10 − friction=0.5" in text
    objs = [json.loads(x) for x in ens.json_lines(groups)]
    assert [o.get("group") for o in objs[:4]] == ["friction=0.5"] * 2 + ["friction=10"] * 2
    assert objs[0]["e"] == {"mean": e.mean, "std": e.std, "ci95": e.ci95, "n": 3}
    assert objs[-1]["difference"] == ["friction=10", "friction=0.5"] and objs[-1]["load_step"] == 1
    assert set(objs[-1]) >= {q.name for q in ens.QUANTITIES}


def test_viz_ensemble_figures_from_the_committed_kind_of_files(tmp_path):
    """viz/ensemble_figures.py draws Figs. 2, 4, 5, 12 from manifest.json + sweep.csv alone."""
    import runpy

    root = tmp_path / "res"
    root.mkdir()
    runs = [{"name": f"friction={mu:g}_seed={s}", "overrides": {"physics.friction": mu, "system.seed": s}}
            for mu in (0.5, 10.0) for s in (1, 2)]
    (root / "manifest.json").write_text(json.dumps({"base_config": {"system": {"n": 9}}, "runs": runs}))
    cols = ["e", "z", "z_without_rattlers", "c_mean", "aspect_ratio_mean", "aspect_ratio_mean_c5", "ba_5"]
    lines = ["run,physics.friction,system.seed,index,p_ext,P_star," + ",".join(cols)]
    for r in runs:
        s = r["overrides"]["system.seed"]
        lines += [f"{r['name']},{r['overrides']['physics.friction']},{s},{i},{0.01 * 2**i},{0.02 * 2**i},"
                  + ",".join(str(1.0 + 0.1 * i + 0.01 * s) for _ in cols) for i in range(3)]
    (root / "sweep.csv").write_text("\n".join(lines) + "\n")
    mod = runpy.run_path(str(Path(__file__).resolve().parents[1] / "viz" / "ensemble_figures.py"))
    assert mod["main"]([str(root), "--out", str(tmp_path / "figs")]) == 0
    pngs = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert pngs == ["fig12.png", "fig2.png", "fig4.png", "fig5.png"]
    assert all((tmp_path / "figs" / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
