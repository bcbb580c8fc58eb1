"""The trend verdicts (tools/trends.py) on synthetic ensembles whose answers are known: each rule
gives its verdict, and the opposite one when the data say the opposite."""

from __future__ import annotations

import numpy as np

from taichi_dem.tools import ensemble as ens
from taichi_dem.tools import trends

P = 3.3e-3 * 2.0 ** np.arange(7)  # p_ext (N/m) of seven load steps
X = np.log10(P)


def _run(mu, seed, e, z, ba, p3=0.6, large=None, alpha=2.05, prefers_exp=None, c_dev=0.0):
    k = len(P)
    zp = np.asarray(z, float)
    large = np.linspace(0.2, 0.01, k) if large is None else np.asarray(large, float)
    exp_ = np.r_[np.zeros(k - 2), 1.0, 1.0] if prefers_exp is None else np.asarray(prefers_exp, float)
    table = {"index": np.arange(k, dtype=float), "p_ext": P, "P_star": P / P[0] * 0.02,
             "e": np.asarray(e, float), "z": zp, "z_pruned": zp, "c_mean": 2 * zp / (zp - 2) + c_dev,
             "c_eq2": 2 * zp / (zp - 2), "triangle_fraction": np.full(k, p3), "large_cell_area": large,
             "tail_alpha": np.r_[alpha, np.full(k - 1, 3.0)], "tail_prefers_exponential": exp_,
             "tail_prefers_truncated_power_law": np.zeros(k),
             **{q.name: np.asarray(ba, float) for q in ens.QUANTITIES if q.section == "shape"}}
    return ens.RunData(f"friction={mu:g}_seed={seed}", {"physics.friction": mu, "system.seed": seed}, table)


def _ensemble(dz=0.3, ba_slope=0.02, curve=0.0, **kw):
    rng = np.random.default_rng(7)
    runs = []
    for mu, z0 in ((0.5, 4.0 + dz), (10.0, 4.0)):
        for seed in (1, 2, 3, 4):
            noise = rng.normal(0, 0.01, len(P))
            e = 1.0 - 0.3 * (X - X[0]) + curve * (X - X[0]) ** 2 + noise
            z = z0 + 0.2 * (X - X[0]) + rng.normal(0, 0.01, len(P))
            ba = 0.8 + ba_slope * (X - X[0]) + rng.normal(0, 0.002, len(P))
            runs.append(_run(mu, seed, e, z, ba, **kw))
    return ens.group_runs(runs)


def _verdicts(groups):
    return {(r[0], r[1]): r[4] for r in trends.trend_rows(groups)}


def test_the_paper_like_ensemble_reproduces_every_trend():
    v = _verdicts(_ensemble())
    assert v[("1 e – log p straight", "friction=0.5")] == "reproduced"
    assert v[("1 friction barely changes e", "friction=10 − friction=0.5")] == "reproduced"
    assert v[("2 lower μ, more contacts", "friction=0.5 − friction=10")] == "reproduced at steps 1, 2, 3, 4, 5, 6, 7"
    assert v[("3 c̄ = 2z̄/(z̄ − 2)", "all runs")] == "reproduced"
    for g in ("friction=0.5", "friction=10"):
        assert v[("4 many triangles", g)] == "reproduced"
        assert v[("4 large cells early, gone late", g)] == "reproduced"
        assert v[("5 power law, α near 2 at low p", g)] == "reproduced"
        assert v[("5 towards exponential at the last steps", g)] == "reproduced"
        assert v[("6 ⟨b/a⟩ rises with p (all cells)", g)] == "reproduced"
        assert v[("6 ⟨b/a⟩ rises with p (c≥10)", g)] == "reproduced"


def test_the_opposite_data_give_the_opposite_verdicts():
    v = _verdicts(_ensemble(dz=-0.3, ba_slope=-0.02, curve=0.4, p3=0.3, large=np.linspace(0.01, 0.2, 7),
                            alpha=3.0, prefers_exp=np.zeros(7), c_dev=1e-3))
    assert v[("1 e – log p straight", "friction=0.5")].startswith("not reproduced")
    assert v[("2 lower μ, more contacts", "friction=0.5 − friction=10")] == "not reproduced at steps 1, 2, 3, 4, 5, 6, 7"
    assert v[("3 c̄ = 2z̄/(z̄ − 2)", "all runs")] == "not reproduced"
    assert v[("4 many triangles", "friction=10")] == "not reproduced"
    assert v[("4 large cells early, gone late", "friction=10")] == "not reproduced"
    assert v[("5 power law, α near 2 at low p", "friction=10")] == "not reproduced"
    assert v[("5 towards exponential at the last steps", "friction=10")] == "not reproduced (no cut-off at the last step)"
    assert v[("6 ⟨b/a⟩ rises with p (all cells)", "friction=10")] == "not reproduced"


def test_a_cut_off_at_every_step_is_no_change_towards_exponential():
    v = _verdicts(_ensemble(prefers_exp=np.ones(7)))
    assert v[("5 towards exponential at the last steps", "friction=0.5")] == (
        "not reproduced (a cut-off already at the first step)")


def test_scatter_larger_than_the_effect_is_said_so():
    v = _verdicts(_ensemble(dz=0.0, ba_slope=0.0))
    assert v[("2 lower μ, more contacts", "friction=0.5 − friction=10")].startswith("not distinguishable from scatter")
    assert v[("6 ⟨b/a⟩ rises with p (all cells)", "friction=0.5")] == "not distinguishable from scatter"


def test_numbers_are_the_fits_of_the_runs():
    groups = _ensemble()
    rows = {(r[0], r[1]): r for r in trends.trend_rows(groups)}
    g = groups[0]
    slopes = [np.polyfit(X, r.table["e"], 1)[0] for r in g.runs]
    s = ens.describe(slopes)
    assert rows[("1 e – log p straight", g.label)][3].startswith(f"{s.mean:.4g} ± {s.ci95:.2g}; ")
    dz = ens.welch(ens.describe([r.table["z"][0] for r in groups[1].runs]),
                   ens.describe([r.table["z"][0] for r in g.runs]))
    assert rows[("2 lower μ, more contacts", "friction=0.5 − friction=10")][3].startswith(
        f"{dz.diff:.3f} ± {dz.ci95:.2g}, ")
    md = trends.trends_markdown(groups)
    assert md == trends.trends_markdown(_ensemble()) and md.startswith("| trend | runs |")


def test_runs_without_cells_are_left_out_of_the_cell_trends():
    runs = [r for g in _ensemble() for r in g.runs]
    for r in runs[:2]:
        r.table["large_cell_area"] = np.full(len(P), np.nan)
    v = _verdicts(ens.group_runs(runs))
    assert v[("4 large cells early, gone late", "friction=10")] == "reproduced"  # 4 runs
    assert v[("4 large cells early, gone late", "friction=0.5")] == "reproduced"  # the other 2


def test_one_run_gives_no_verdict_that_needs_an_interval():
    runs = [r for g in _ensemble() for r in g.runs]
    one = [r for r in runs if r.config["physics.friction"] == 0.5] + runs[-1:]  # mu = 10: 1 run
    rows = trends.trend_rows(ens.group_runs(one))
    v = {(r[0], r[1]): r[4] for r in rows}
    assert v[("2 lower μ, more contacts", "friction=0.5 − friction=10")] == trends.FEW
    assert v[("1 friction barely changes e", "friction=10 − friction=0.5")] == trends.FEW
    for t in ("4 many triangles", "4 large cells early, gone late", "5 power law, α near 2 at low p",
              "6 ⟨b/a⟩ rises with p (all cells)"):
        assert v[(t, "friction=10")] == trends.FEW, t
        assert v[(t, "friction=0.5")] != trends.FEW, t
    assert all("|" not in cell for r in rows for cell in r)  # Markdown table cells
