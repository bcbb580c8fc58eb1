"""``taichi-dem ensemble DIR``: statistics over the seeds of a sweep (docs/sweeps.md).

The runs of a sweep directory (``DIR/runs/<name>/run.h5``, in the order of ``DIR/manifest.json``)
form groups: by default the runs that differ only in ``system.seed`` (and in ``[output]`` /
``[backend]`` keys, which change no result, e.g. frames for seed 1 only); ``by`` groups by the
given dotted keys alone. Per group and load step (load step k of every run of a group must have
the same p_ext), every quantity of :data:`QUANTITIES` gets its mean, sample standard deviation
(ddof 1), the half-width of its 95 % Student-t confidence interval of the mean,
t(0.975, n - 1) s / sqrt(n), and the count n of runs with a finite value. Between every two
groups (in group order, B - A) and per load step the difference of the means gets its Welch
95 % interval: t(0.975, nu) sqrt(s_A^2/n_A + s_B^2/n_B), nu the Welch-Satterthwaite degrees of
freedom; it is flagged (``*``) where that interval excludes zero, i.e. where the difference
exceeds the sample-to-sample scatter at the 5 % level.

:data:`QUANTITIES` is the one list of ensemble quantities: a quantity reads a column of the
load-step table or a field of the run's cells (:class:`~taichi_dem.analysis.results.LoadStepCells`
from ``run.cells.h5``, which the sweep writes); a new quantity is one more entry. Output: text
tables, ``--markdown`` (deterministic: the same runs give the same bytes), ``--json`` (one
object per group and load step, then one per difference and load step) and ``--out
REPORT.html`` (:mod:`.ensemble_report`: Figs. 2, 4, 5 and 12 with 95 % error bars).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path
from typing import Callable

import numpy as np
from scipy import stats as sps

from taichi_dem.analysis.results import LoadStepCells, read_cells
from taichi_dem.analysis.stats import order_distribution
from taichi_dem.protocol.resume import SAFE_SECTIONS
from taichi_dem.storage.attrs import flatten
from taichi_dem.storage.reader import RunReader
from taichi_dem.tools.sweep import config_keys, labels, run_name

CONFIDENCE = 0.95


def triangle_fraction(st: LoadStepCells) -> float:
    """Fraction of the cells that are triangles (c = 3): P(3) of Fig. 7."""
    pc = order_distribution(st.order)
    return float(pc["P"][pc["c"] == 3].sum()) if pc["c"].size else math.nan


@dataclass(frozen=True)
class Quantity:
    """An ensemble quantity: ``name`` (JSON key), ``label`` (tables, figures), and where it is
    read: a load-step table ``column`` or a function ``cell`` of a load step's cells."""

    name: str
    label: str
    column: str | None = None
    cell: Callable[[LoadStepCells], float] | None = None


QUANTITIES: tuple[Quantity, ...] = (
    Quantity("e", "e", column="e"),
    Quantity("z", "z̄", column="z"),
    Quantity("z_without_rattlers", "z̄ (no rattlers)", column="z_without_rattlers"),
    Quantity("c_mean", "c̄", cell=lambda st: st.c_mean),
    Quantity("triangle_fraction", "P(c=3)", cell=triangle_fraction),
    Quantity("aspect_ratio_mean", "⟨b/a⟩", cell=lambda st: st.aspect_ratio_mean),
    Quantity("tail_alpha", "α (v_c tail)", cell=lambda st: st.fit["alpha"]),
)
BY_NAME = {q.name: q for q in QUANTITIES}


# ----------------------------------------------------------------------------- statistics
@dataclass(frozen=True)
class Stat:
    """mean, std (ddof 1), ci95 (half-width of the Student-t interval of the mean), n (finite
    values); nan where n is too small (std, ci95 need n >= 2)."""

    mean: float
    std: float
    ci95: float
    n: int


def describe(values) -> Stat:
    """:class:`Stat` of the finite ``values``."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    n = int(v.size)
    if n == 0:
        return Stat(math.nan, math.nan, math.nan, 0)
    if n == 1:
        return Stat(float(v[0]), math.nan, math.nan, 1)
    std = float(v.std(ddof=1))
    return Stat(float(v.mean()), std, float(sps.t.ppf(0.5 + CONFIDENCE / 2, n - 1) * std / math.sqrt(n)), n)


@dataclass(frozen=True)
class Difference:
    """B - A of two means: diff, ci95 (Welch half-width), df (Welch-Satterthwaite), flagged
    (the interval excludes 0)."""

    diff: float
    ci95: float
    df: float
    flagged: bool


def welch(a: Stat, b: Stat) -> Difference:
    """The difference of the means b - a with its Welch 95 % interval (module docstring)."""
    diff = b.mean - a.mean
    if a.n < 2 or b.n < 2:
        return Difference(diff, math.nan, math.nan, False)
    va, vb = a.std**2 / a.n, b.std**2 / b.n
    se2 = va + vb
    if se2 == 0:  # no scatter at all: any difference exceeds it
        return Difference(diff, 0.0, float(a.n + b.n - 2), diff != 0)
    df = se2**2 / (va**2 / (a.n - 1) + vb**2 / (b.n - 1))
    ci = float(sps.t.ppf(0.5 + CONFIDENCE / 2, df) * math.sqrt(se2))
    return Difference(diff, ci, float(df), bool(abs(diff) > ci))


# ----------------------------------------------------------------------------- runs and groups
@dataclass
class RunData:
    """One run of the sweep: name, flattened config, load-step table, cells (None: no file)."""

    name: str
    config: dict
    table: dict[str, np.ndarray]
    cells: list[LoadStepCells] | None

    def value(self, q: Quantity, i: int) -> float:
        """Quantity ``q`` at load step ``i`` (nan where the cells do not reach it)."""
        if q.column is not None:
            return float(self.table[q.column][i])
        if self.cells is None or i >= len(self.cells):
            return math.nan
        return float(q.cell(self.cells[i]))


def load_runs(sweep_dir: str | Path) -> list[RunData]:
    """The runs of a sweep directory with a run file, in manifest order (else by name)."""
    root = Path(sweep_dir)
    if not (root / "runs").is_dir():
        raise FileNotFoundError(f"{root} is not a sweep directory: it has no runs/ folder "
                                "(taichi-dem sweep SWEEP.toml --out DIR writes one)")
    manifest = root / "manifest.json"
    names = ([r["name"] for r in json.loads(manifest.read_text())["runs"]] if manifest.exists()
             else sorted(p.name for p in (root / "runs").iterdir()))
    out = []
    for name in names:
        path = root / "runs" / name / "run.h5"
        if not path.exists():
            continue
        with RunReader(path) as run:
            config, table = flatten(run.config), run.load_steps()
        try:
            cells = read_cells(path)
        except FileNotFoundError:
            cells = None
        out.append(RunData(name, config, table, cells))
    if not out:
        raise FileNotFoundError(f"{root}/runs holds no run file yet")
    return out


@dataclass
class Group:
    """Runs pooled as one ensemble: label ("friction=0.5"), the key values, the runs."""

    label: str
    keys: dict
    runs: list[RunData]


def _ignored(key: str) -> bool:
    return key == "system.seed" or key.split(".")[0] in SAFE_SECTIONS


def group_runs(runs: list[RunData], by: list[str] | None = None) -> list[Group]:
    """Groups of ``runs`` (module docstring), ordered by their key values."""
    if by is not None:
        unknown = [k for k in by if k not in config_keys()]
        if unknown:
            raise ValueError(f"--by {unknown}: not config keys (section.key, e.g. physics.friction)")
        keys = list(by)
    else:
        keys = [k for k in runs[0].config if not _ignored(k)
                and any(r.config.get(k) != runs[0].config[k] for r in runs)]
    label_of = labels(keys)
    groups: dict[tuple, Group] = {}
    for r in runs:
        vals = {k: r.config.get(k) for k in keys}
        key = tuple(json.dumps(v) for v in vals.values())
        if key not in groups:
            label = run_name(vals, label_of) or "all"
            groups[key] = Group(label, vals, [])
        groups[key].runs.append(r)
    return [groups[k] for k in sorted(groups, key=lambda t: [json.loads(x) for x in t])]


@dataclass
class StepStats:
    """One load step of a group: index, p_ext (N/m), P_star, runs (count), stats by quantity."""

    index: int
    p_ext: float
    P_star: float
    runs: int
    stats: dict[str, Stat]


def group_stats(group: Group) -> list[StepStats]:
    """Per load step statistics of every quantity (ValueError if the runs' p_ext differ)."""
    out = []
    for i in range(max(len(r.table["index"]) for r in group.runs)):
        have = [r for r in group.runs if i < len(r.table["index"])]
        p_ext = {float(r.table["p_ext"][i]) for r in have}
        if len(p_ext) > 1:
            raise ValueError(f"group {group.label}: load step {i + 1} has p_ext {sorted(p_ext)} "
                             "in different runs; group by the key that changes the program (--by)")
        out.append(StepStats(i, p_ext.pop(), float(have[0].table["P_star"][i]), len(have),
                             {q.name: describe([r.value(q, i) for r in have]) for q in QUANTITIES}))
    return out


def differences(a: list[StepStats], b: list[StepStats]) -> list[tuple[StepStats, dict[str, Difference]]]:
    """Per common load step (same p_ext) of two groups: {quantity: B - A}."""
    out = []
    for sa, sb in zip(a, b):
        if sa.p_ext != sb.p_ext:
            break
        out.append((sa, {q.name: welch(sa.stats[q.name], sb.stats[q.name]) for q in QUANTITIES}))
    return out


# ----------------------------------------------------------------------------- tables
def _num(v: float, digits: int = 4) -> str:
    return f"{v:.{digits}g}" if math.isfinite(v) else "–"


def _cell(s: Stat, runs: int) -> str:
    text = _num(s.mean) + (f" ± {_num(s.ci95, 2)}" if math.isfinite(s.ci95) else "")
    return text + (f" (n={s.n})" if s.n != runs else "")


def _render(head: list[str], rows: list[list[str]], markdown: bool) -> str:
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"
    widths = [max(len(h), *(len(r[j]) for r in rows)) if rows else len(h) for j, h in enumerate(head)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(head, widths))]
    return "\n".join(lines + ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]) + "\n"


def tables(groups: list[Group], markdown: bool = False) -> str:
    """Every group's table, then every difference table (module docstring)."""
    per = {g.label: group_stats(g) for g in groups}
    head = ["step", "P*", "p_ext (N/m)", "runs"] + [q.label for q in QUANTITIES]
    title = "### " if markdown else ""
    parts = []
    for g in groups:
        rows = [[str(s.index + 1), _num(s.P_star), _num(s.p_ext), str(s.runs)]
                + [_cell(s.stats[q.name], s.runs) for q in QUANTITIES] for s in per[g.label]]
        names = ", ".join(r.name for r in g.runs)
        parts.append(f"{title}{g.label}: mean ± 95 % CI over {len(g.runs)} runs ({names})\n\n"
                     + _render(head, rows, markdown))
    for a, b in combinations(groups, 2):
        head_d = ["step", "P*"] + [f"Δ{q.label}" for q in QUANTITIES]
        rows = [[str(s.index + 1), _num(s.P_star)]
                + [_num(d[q.name].diff) + (f" ± {_num(d[q.name].ci95, 2)}" if math.isfinite(
                    d[q.name].ci95) else "") + (" *" if d[q.name].flagged else "")
                   for q in QUANTITIES]
                for s, d in differences(per[a.label], per[b.label])]
        parts.append(f"{title}{b.label} − {a.label}: difference ± Welch 95 % CI (* the "
                     "interval excludes 0)\n\n" + _render(head_d, rows, markdown))
    return "\n".join(parts)


def _finite(v: float):
    return v if math.isfinite(v) else None


def json_lines(groups: list[Group]) -> list[str]:
    """One JSON object per group and load step, then per difference and load step."""
    per = {g.label: group_stats(g) for g in groups}
    out = []
    for g in groups:
        for s in per[g.label]:
            out.append(json.dumps({"group": g.label, "keys": g.keys, "load_step": s.index,
                                   "P_star": _finite(s.P_star), "p_ext": s.p_ext, "runs": s.runs,
                                   **{q: {k: _finite(float(v)) for k, v in vars(st).items()}
                                      for q, st in s.stats.items()}}))
    for a, b in combinations(groups, 2):
        for s, d in differences(per[a.label], per[b.label]):
            out.append(json.dumps({"difference": [b.label, a.label], "load_step": s.index,
                                   "P_star": _finite(s.P_star), "p_ext": s.p_ext,
                                   **{q: {"diff": _finite(x.diff), "ci95": _finite(x.ci95),
                                          "df": _finite(x.df), "flagged": x.flagged}
                                      for q, x in d.items()}}))
    return out


def ensemble_command(args) -> int:
    """``taichi-dem ensemble DIR [--by KEY ...] [--json] [--markdown] [--out REPORT.html]``."""
    groups = group_runs(load_runs(args.sweep_dir), args.by)
    if args.json:
        for line in json_lines(groups):
            print(line)
    else:
        print(tables(groups, markdown=args.markdown), end="")
    if args.out:
        from taichi_dem.tools.ensemble_report import write_report  # matplotlib: lazy

        print(f"wrote {write_report(groups, args.out, args.sweep_dir)}")
    return 0
