"""Every figure runs headless on small run files and writes a non-empty image."""

from __future__ import annotations

import os
import subprocess
import sys

import imageio.v3 as iio
import pytest

import conftest_figures as CF
from taichi_dem.pictures import figures as F


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    p1 = CF.make_run_file(d / "mu05.h5", mu=0.5, n_steps=4, seed=0)
    p2 = CF.make_run_file(d / "mu10.h5", mu=10.0, n_steps=3, seed=3)
    return [F.load_run(p1), F.load_run(p2)]


def _nonempty_png(path):
    assert os.path.getsize(path) > 1000
    im = iio.imread(path)
    assert im.ndim == 3 and im.shape[0] > 100 and im.shape[1] > 100
    assert im[..., :3].std() > 5          # not a blank canvas


def test_run_data_labels_and_steps(runs):
    assert [r.label for r in runs] == ["μ = 0.5", "μ = 10"]
    assert runs[0].n_steps == 4 and runs[1].n_steps == 3
    assert len(runs[0].cells) == 4


@pytest.mark.parametrize("name", list(F.FIGURES))
def test_every_figure_writes_a_nonempty_image(runs, tmp_path, name):
    kw = {} if name == "fig03" else {"pdf": name in ("fig02", "fig05")}
    paths = F.FIGURES[name](runs, str(tmp_path), **kw)
    assert paths
    for p in paths:
        if p.endswith(".png"):
            _nonempty_png(p)
        else:
            assert p.endswith(".pdf") and open(p, "rb").read(5) == b"%PDF-"


def test_cell_figures_explain_missing_companion_file(tmp_path):
    p = CF.make_run_file(tmp_path / "run.h5", n_steps=2, with_cells=False)
    rd = F.load_run(p)
    assert rd.cells is None  # a cells file exists only if with_cells; never here
    msgs = []
    out = F.make_figures([rd], str(tmp_path / "figs"), pdf=False, log=msgs.append)
    assert {"fig02", "fig03", "fig04"} <= set(out)
    assert "fig05" not in out and "fig12" not in out
    skipped = [m for m in msgs if m.startswith("fig05")]
    assert skipped
    assert "taichi-dem cells" in skipped[0]


def test_run_in_progress_gives_figures_of_steps_done(tmp_path):
    """Cells only for the first steps (analysis lagging behind the run)."""
    p = CF.make_run_file(tmp_path / "run.h5", n_steps=3)
    rd = F.load_run(p)
    rd.cells = rd.cells[:2]
    out = F.make_figures([rd], str(tmp_path / "figs"), pdf=False, which=["fig02", "fig12"])
    assert set(out) == {"fig02", "fig12"}


def test_make_figures_script(runs, tmp_path):
    script = os.path.join(os.path.dirname(__file__), "..", "viz", "make_figures.py")
    r = subprocess.run([sys.executable, script, runs[0].path, runs[1].path, "--out",
                        str(tmp_path), "--no-pdf", "--only", "fig02", "fig04"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(tmp_path)) == ["fig02_e_logp.png", "fig04_z_e.png"]
