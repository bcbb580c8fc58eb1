"""The HTML report: self-contained, every figure embedded, the per-step table present."""

from __future__ import annotations

import base64
import math
import re

import pytest

import conftest_figures as CF
from taichi_dem.pictures import report as REP
from taichi_dem.cli import main as cli_main
from taichi_dem.pictures.figures import FIGURES, load_run


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("rep")
    return [CF.make_run_file(d / "a.h5", mu=0.5, n_steps=3, seed=0),
            CF.make_run_file(d / "b.h5", mu=10.0, n_steps=3, seed=3)]


def test_report_contains_every_figure_and_the_table(two_runs, tmp_path):
    out = tmp_path / "r.html"
    assert cli_main(["report", *two_runs, "--out", str(out)]) == 0
    text = out.read_text(encoding="utf-8")
    assert "http://" not in text and "https://" not in text and "<script" not in text
    imgs = re.findall(r"<img alt='([^']+)' src='data:image/png;base64,([A-Za-z0-9+/=]+)'", text)
    names = {n for n, _ in imgs}
    for key in FIGURES:
        assert any(n.startswith(key) for n in names), key
    for _, b64 in imgs:
        assert base64.b64decode(b64)[:8] == b"\x89PNG\r\n\x1a\n"
    # per-step table: one table per run, 3 rows each, with its headings
    assert text.count("<th>c̄</th>") == 2 and text.count("<th>⟨b/a⟩</th>") == 2
    assert "α (power law)" in text and "p_gof" in text and "R norm. vs lognormal" in text
    assert "<th>e_union</th>" in text and "<th>static</th>" in text
    assert text.count("<tr><td>3</td>") == 2           # step 3 of each run
    assert "μ = 0.5" in text and "μ = 10" in text
    assert "steps/s" in text and "[physics]" in text and "mu = 10.0" in text


def test_step_table_values(two_runs):
    rd = load_run(two_runs[0])
    head, rows = REP.step_table(rd)
    assert len(rows) == 3 and len(rows[0]) == len(head)
    i_c, i_pred = head.index("c̄"), head.index("2z̄/(z̄−2)")
    for r in rows:   # exact Euler relation on the torus for the fixture packings
        assert abs(r[i_c] - r[i_pred]) < 1e-9
    assert rows[0][head.index("e")] == pytest.approx(0.6)
    assert rows[0][head.index("e_union")] == pytest.approx(0.62) and rows[0][head.index("static")] == "yes"
    for r, st in zip(rows, rd.cells):  # the tail columns are the cells file's CSN fit
        assert r[head.index("α (power law)")] == st.tail["alpha"] or math.isnan(st.tail["alpha"])
        assert r[head.index("x_min")] == st.tail["xmin"] or math.isnan(st.tail["xmin"])
        assert r[head.index("R norm. vs truncated power law")] == st.tail["lr_truncated_power_law_norm"] \
            or math.isnan(st.tail["lr_truncated_power_law_norm"])
        assert r[head.index("preferred")] == st.tail["preferred"].replace("_", " ")
        assert r[head.index("⟨b/a⟩ vertex ellipse")] == st.ellipse_aspect_ratio_mean


def test_report_without_cells_explains(tmp_path):
    p = CF.make_run_file(tmp_path / "nocells.h5", n_steps=2, with_cells=False)
    out = tmp_path / "r.html"
    assert REP.report_command([p], str(out)) == 0
    text = out.read_text(encoding="utf-8")
    assert "fig02" in text and "fig04" in text and "class='warn'" in text
    assert "fig05" not in text.split("<h2>Figures</h2>")[1].split("<h3>Notes")[0]


def test_report_missing_run_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        REP.report_command([str(tmp_path / "nope.h5")], str(tmp_path / "r.html"))
