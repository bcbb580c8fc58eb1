"""The HTML report of ``taichi-dem ensemble DIR --out REPORT.html``: the paper's Figs. 2, 4, 5 and
12 with the ensemble means of every group and their 95 % Student-t intervals as error bars
(:mod:`.ensemble`), the tables of the ensemble, and the runs. Self-contained (figures as base64
PNG), written through :func:`taichi_dem.storage.durable.atomic_write`.
"""

from __future__ import annotations

import base64
import html
import io
import time
from pathlib import Path

import numpy as np

from taichi_dem import __version__
from taichi_dem.analysis.cells import mean_order_of_z
from taichi_dem.storage.durable import atomic_write
from taichi_dem.tools.ensemble import BY_NAME, QUANTITIES, Group, group_stats, tables

_CSS = """body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em;color:#222}
pre{background:#f6f6f6;padding:0.5em;font-size:12px;overflow-x:auto}
figure{display:inline-block;margin:0.5em;vertical-align:top}
figure img{max-width:520px;border:1px solid #ddd}"""


def _series(group: Group, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(means, 95 % half-widths; nan where undefined) of quantity ``name`` per load step."""
    st = [s.stats[name] for s in group_stats(group)]
    return np.array([s.mean for s in st]), np.array([s.ci95 for s in st])


def _p_ext(group: Group) -> np.ndarray:
    return np.array([s.p_ext for s in group_stats(group)])


def figures(groups: list[Group]) -> dict[str, bytes]:
    """{title: PNG bytes} of Figs. 2, 4, 5 and 12 (means of each group, 95 % error bars)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    def png(fig) -> bytes:
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
        plt.close(fig)
        return buf.getvalue()

    def bars(ax, x, y, xerr=None, yerr=None, **kw):
        ax.errorbar(x, y, xerr=None if xerr is None else np.nan_to_num(xerr),
                    yerr=None if yerr is None else np.nan_to_num(yerr), capsize=3, **kw)

    out = {}
    fig, ax = plt.subplots(figsize=(5, 4))
    for k, g in enumerate(groups):
        e, de = _series(g, "e")
        bars(ax, _p_ext(g), e, yerr=de, fmt="o-", color=f"C{k}", label=g.label)
    ax.set_xscale("log")
    ax.set(xlabel="external pressure p_ext (N/m)", ylabel="void ratio e",
           title="Fig. 2: e – log p (ensemble mean, 95 % CI)")
    ax.legend(fontsize=8)
    out["Fig. 2"] = png(fig)

    fig, ax = plt.subplots(figsize=(5, 4))
    for k, g in enumerate(groups):
        e, de = _series(g, "e")
        for name, style in (("z", "o-"), ("z_without_rattlers", "s--")):
            z, dz = _series(g, name)
            bars(ax, e, z, xerr=de, yerr=dz, fmt=style, color=f"C{k}", mfc="none" if "--" in style else None,
                 label=f"{g.label}, {BY_NAME[name].label}")
    ax.set(xlabel="void ratio e", ylabel="mean coordination number z̄",
           title="Fig. 4: z̄ versus e (ensemble mean, 95 % CI)")
    ax.legend(fontsize=7)
    out["Fig. 4"] = png(fig)

    fig, ax = plt.subplots(figsize=(5, 4))
    zs = []
    for k, g in enumerate(groups):
        z, dz = _series(g, "z_without_rattlers")
        c, dc = _series(g, "c_mean")
        zs.append(z)
        bars(ax, z, c, xerr=dz, yerr=dc, fmt="o", color=f"C{k}", label=g.label)
    zall = np.concatenate(zs)
    zall = zall[np.isfinite(zall)]
    if zall.size:
        zz = np.linspace(max(2.2, zall.min() - 0.2), zall.max() + 0.2, 100)
        ax.plot(zz, mean_order_of_z(zz), "k-", lw=1, label="c̄ = 2z̄/(z̄ − 2)")
    ax.set(xlabel="z̄ without rattlers (pruned contact graph)", ylabel="mean cell order c̄",
           title="Fig. 5: c̄ versus z̄ (ensemble mean, 95 % CI)")
    ax.legend(fontsize=8)
    out["Fig. 5"] = png(fig)

    classes = [q for q in QUANTITIES if q.section == "shape" and q.name.startswith("ba_")]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for k, g in enumerate(groups):
        ba, dba = _series(g, "aspect_ratio_mean")
        bars(axes[0], _p_ext(g), ba, yerr=dba, fmt="o-", color=f"C{k}", label=f"{g.label}, all cells")
        ba5, dba5 = _series(g, "aspect_ratio_mean_c5")
        bars(axes[0], _p_ext(g), ba5, yerr=dba5, fmt="s--", color=f"C{k}", mfc="none",
             label=f"{g.label}, c ≥ 5")
        for j, q in enumerate(classes):
            y, dy = _series(g, q.name)
            bars(axes[1], _p_ext(g), y, yerr=dy, fmt="o-" if k == 0 else "s--", color=f"C{j}",
                 mfc=None if k == 0 else "none", label=f"{g.label}, {q.label}")
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xlabel("external pressure p_ext (N/m)")
        ax.legend(fontsize=6)
    axes[0].set(ylabel="⟨b/a⟩ (area tensor)", title="Fig. 12: ⟨b/a⟩ versus p (ensemble mean, 95 % CI)")
    axes[1].set(title="at fixed order c (one colour per class)")
    out["Fig. 12"] = png(fig)
    return out


def write_report(groups: list[Group], out: str | Path, sweep_dir: str | Path) -> Path:
    """Write the report to ``out`` atomically; returns its path."""
    figs = figures(groups)
    no_cells = [r.name for g in groups for r in g.runs
                if not np.isfinite(r.table.get("c_mean", np.array([np.nan]))).any()]
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>ensemble of {html.escape(str(sweep_dir))}"
             f"</title><style>{_CSS}</style></head><body>",
             f"<h1>Ensemble of {html.escape(str(sweep_dir))}</h1>",
             f"<p>taichi-dem {__version__}, {time.strftime('%Y-%m-%d %H:%M:%S')}; "
             f"{len(groups)} groups, {sum(len(g.runs) for g in groups)} runs. Error bars and ± are "
             "the 95 % Student-t confidence intervals of the mean over the runs of a group.</p>"]
    if no_cells:
        parts.append(f"<p>No cells file for {html.escape(', '.join(no_cells))}: their cell "
                     "quantities are left out (the sweep writes them to sweep.csv once a run's cells file exists: run the sweep again).</p>")
    for title, data in figs.items():
        parts.append(f"<figure><img alt='{title}' src='data:image/png;base64,"
                     f"{base64.b64encode(data).decode()}'><figcaption>{title}</figcaption></figure>")
    parts.append(f"<h2>Tables</h2><pre>{html.escape(tables(groups))}</pre></body></html>")
    return atomic_write(out, lambda tmp: Path(tmp).write_text("\n".join(parts)))
