"""``taichi-dem report RUN.h5 [RUN2.h5 ...] --out REPORT.html``: one self-contained HTML page.

Contents: run metadata (config TOML, schema/package version, wall time, steps/s), a per-step
table for each run (p, P*, e, e_union, z̄, the static check, c̄, ⟨b/a⟩ by both shape
estimators and the Clauset-Shalizi-Newman tail fit of P(v_c/v_g), the one of
:func:`taichi_dem.analysis.stats.cell_statistics`), and every figure of
:mod:`taichi_dem.pictures.figures` embedded as base64 PNG.  Cell columns and figures need the
cells companion file (``taichi-dem cells RUN.h5``); without it the page says so and shows the
rest.  The page is written through :func:`taichi_dem.storage.durable.atomic_write`.
"""

from __future__ import annotations

import base64
import html
import math
import os
import sys
import tempfile
import time

import numpy as np

from taichi_dem import __version__
from taichi_dem.analysis.cells import mean_order_of_z
from taichi_dem.analysis.tailfit import ALTERNATIVES
from taichi_dem.pictures.figures import FIGURES, RunData, load_run, make_figures
from taichi_dem.storage.durable import atomic_write

_CSS = """body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em;color:#222}
table{border-collapse:collapse;font-size:13px;margin:0.5em 0}
td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}th{background:#eee}
pre{background:#f6f6f6;padding:0.5em;font-size:12px;overflow-x:auto}
figure{display:inline-block;margin:0.5em;vertical-align:top}
figure img{max-width:520px;border:1px solid #ddd}.warn{color:#a40}"""


def _fmt(v, nd=4) -> str:
    if v is None:
        return "–"
    if isinstance(v, str):
        return html.escape(v)
    try:
        f = float(v)
    except (TypeError, ValueError):
        return html.escape(str(v))
    if not math.isfinite(f):
        return "–"
    if f == int(f) and abs(f) < 1e6 and not isinstance(v, float):
        return str(int(f))
    return f"{f:.{nd}g}"


def step_table(run: RunData) -> tuple[list[str], list[list]]:
    """Header and rows of the per-step table of one run (cell columns empty for the load steps
    without cells)."""
    head = ["step", "p_ext (N/m)", "p (N/m)", "P*", "e", "e_union", "z̄ (all)", "z̄ (no rattlers)",
            "equilibrated", "static", "c̄", "2z̄/(z̄−2)", "⟨b/a⟩", "⟨b/a⟩ vertex ellipse",
            "cells", "x_min", "α (power law)", "± α", "p_gof",
            *(f"R norm. vs {a.replace('_', ' ')}" for a in ALTERNATIVES), "preferred"]
    s = run.steps
    cells = {st.load_step: st for st in run.cells or []}
    rows = []
    for i in range(run.n_steps):
        row = [int(s["index"][i]) + 1] + [s[c][i] for c in ("p_ext", "p", "P_star", "e", "e_union",
                                                               "z", "z_without_rattlers")]
        row.append("yes" if s["equilibrated"][i] else "no")
        row.append({1: "yes", 0: "no"}.get(int(s["static"][i]), "–"))  # -1: no hold test
        st = cells.get(int(s["index"][i]))
        if st is None:
            row += [None] * (len(head) - len(row))
        else:
            t = st.tail
            row += [st.c_mean, float(mean_order_of_z(st.z)), st.aspect_ratio_mean,
                    st.ellipse_aspect_ratio_mean, st.n_cells, t["xmin"], t["alpha"], t["alpha_err"],
                    t["p_gof"], *(t[f"lr_{a}_norm"] for a in ALTERNATIVES),
                    t["preferred"].replace("_", " ")]
        rows.append(row)
    return head, rows


def _html_table(head, rows) -> str:
    h = "".join(f"<th>{html.escape(x)}</th>" for x in head)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(v)}</td>" for v in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def _metadata(run: RunData) -> str:
    s = run.steps
    wall = float(np.nansum(s["wall_s"]))
    nsteps = float(np.nansum(s["steps"]))
    rate = nsteps / wall if wall > 0 else float("nan")
    items = [("file", run.path), ("label", run.label), ("run-file schema version", run.version),
             ("particles", run.n_particles), ("disc radius R (m)", run.radius),
             ("load steps recorded", run.n_steps), ("snapshots", run.n_snapshots),
             ("wall time of the load steps (s)", wall), ("time steps", nsteps),
             ("steps/s", rate),
             ("cells", "yes" if run.cells else (run.cells_error or "no"))]
    tab = "<table>" + "".join(f"<tr><th style='text-align:left'>{html.escape(k)}</th>"
                              f"<td style='text-align:left'>{_fmt(v, 6)}</td></tr>"
                              for k, v in items) + "</table>"
    toml = run.config_toml or repr(run.config)
    return tab + f"<details><summary>config</summary><pre>{html.escape(toml)}</pre></details>"


def _img(path: str) -> str:
    with open(path, "rb") as fh:
        b64 = base64.b64encode(fh.read()).decode("ascii")
    name = os.path.basename(path)
    return (f"<figure><img alt='{html.escape(name)}' src='data:image/png;base64,{b64}'>"
            f"<figcaption>{html.escape(name)}</figcaption></figure>")


def build_report(paths: list[str], out: str, log=print) -> str:
    """Write the HTML report for the run files ``paths`` to ``out``; returns ``out``."""
    t0 = time.time()
    runs = [load_run(p) for p in paths]
    msgs: list[str] = []

    def collect(m):
        msgs.append(m)
        log(m)

    with tempfile.TemporaryDirectory() as tmp:
        figs = make_figures(runs, tmp, pdf=False, log=collect)
        parts = [f"<!doctype html><html><head><meta charset='utf-8'>"
                 f"<title>taichi-dem report</title><style>{_CSS}</style></head><body>",
                 "<h1>taichi-dem report</h1>",
                 f"<p>taichi-dem {html.escape(__version__)}, generated "
                 f"{time.strftime('%Y-%m-%d %H:%M:%S')}; runs: "
                 + ", ".join(html.escape(r.label) for r in runs) + "</p>"]
        for r in runs:
            parts.append(f"<h2>Run {html.escape(r.label)}</h2>")
            parts.append(_metadata(r))
            if not r.cells:
                parts.append(f"<p class='warn'>{html.escape(r.cells_error or 'no cells')}</p>")
            parts.append("<h3>Per load step</h3>")
            parts.append(_html_table(*step_table(r)))
        parts.append("<p>e counts each overlap lens twice (the paper's definition), e_union "
                     "once (exact union area of the discs). static: the hold test after the "
                     "load step (servo off, box fixed) kept pressure, z̄ and the largest "
                     "displacement within the loading.hold_*_tol tolerances (– : no hold "
                     "test). ⟨b/a⟩: area second-moment tensor; vertex ellipse: the ellipse "
                     "through the cell's vertices. Tail of P(v<sub>c</sub>/v<sub>g</sub>) by "
                     "Clauset–Shalizi–Newman (cells holding a floating cluster excluded): "
                     "x<sub>min</sub> minimising the KS distance, maximum-likelihood α ± its "
                     "standard error, bootstrap goodness of fit p_gof (the power law is ruled "
                     "out below 0.1), normalised log-likelihood ratios R/(s√n) against each "
                     "alternative (&gt; 0 favours the power law); 'preferred' is the "
                     "alternative a test favours at p &lt; 0.1, else 'none' if p_gof &lt; 0.1, "
                     "else 'power law' (analysis/tailfit.py).</p>")
        parts.append("<h2>Figures</h2>")
        for name in FIGURES:
            for p in figs.get(name, []):
                if p.endswith(".png"):
                    parts.append(_img(p))
        if msgs:
            parts.append("<h3>Notes</h3><ul>" + "".join(f"<li>{html.escape(m)}</li>"
                                                       for m in msgs) + "</ul>")
        parts.append(f"<p>report built in {time.time() - t0:.1f} s</p></body></html>")
    text = "\n".join(parts)
    atomic_write(out, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return out


def report_command(paths: list[str], out: str) -> int:
    """CLI entry: ``taichi-dem report RUN.h5 [RUN2.h5 ...] --out REPORT.html``."""
    for p in paths:
        if not os.path.exists(p):
            raise FileNotFoundError(f"run file {p} does not exist")
    build_report(list(paths), out, log=lambda m: print(m, file=sys.stderr))
    print(f"wrote {out}")
    return 0
