"""``taichi-dem ensemble DIR [DIR ...]``: statistics over the seeds of sweeps (docs/sweeps.md).

The ensemble reads only the small files a sweep directory keeps (and that can be committed):
``DIR/manifest.json`` (the base config and each run's overrides: the run's config) and
``DIR/sweep.csv`` (one row per run and load step: the load-step table and the cell quantities of
:data:`QUANTITIES`, which the sweep computes from each run's cells file when the run is done).
Runs of several directories are pooled (their names prefixed with the directory's name).

Groups: by default the runs that differ only in ``system.seed`` (and in ``[output]`` /
``[backend]`` keys, which change no result, e.g. frames for seed 1 only); ``by`` groups by the
given dotted keys alone. Per group and load step (load step k of every run of a group must have
the same p_ext), every quantity gets its mean, sample standard deviation (ddof 1), the
half-width of its 95 % Student-t confidence interval of the mean,
t(0.975, n - 1) s / sqrt(n), and the count n of runs with a finite value. Between every two
groups that differ in one key (friction at the same rule; the rule at the same friction; all
pairs when ``by`` is given), in group order B - A, and per load step the difference of the
means gets its Welch 95 % interval: t(0.975, nu) sqrt(s_A^2/n_A + s_B^2/n_B), nu the
Welch-Satterthwaite degrees of freedom; it is flagged (``*``) where that interval excludes zero,
i.e. where the difference exceeds the sample-to-sample scatter at the 5 % level.

:data:`QUANTITIES` is the one list of ensemble quantities, in the tables of :data:`SECTIONS`: a
quantity is a column of the load-step table, or a function ``cell`` of a load step's cells
(:class:`~taichi_dem.analysis.results.LoadStepCells`) that :func:`cell_columns` evaluates for
``sweep.csv``; a new quantity is one more entry. Output: text tables, ``--markdown``
(deterministic: the same files give the same bytes), ``--json`` (one object per group and load
step, then one per difference and load step), ``--trends`` (the paper's six trends tested on
the ensemble: :mod:`.trends`) and ``--out REPORT.html`` (:mod:`.ensemble_report`: Figs. 2, 4,
5 and 12 with 95 % error bars).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path
from typing import Callable

import numpy as np
from scipy import stats as sps

from taichi_dem.analysis.cells import mean_order_of_z
from taichi_dem.analysis.results import LoadStepCells
from taichi_dem.analysis.stats import order_distribution
from taichi_dem.protocol.resume import SAFE_SECTIONS
from taichi_dem.storage.attrs import flatten
from taichi_dem.tools.markdown import table as markdown_table
from taichi_dem.tools.sweep import config_keys, labels, run_name

CONFIDENCE = 0.95
MANIFEST = "manifest.json"
CSV_FILE = "sweep.csv"
LARGE_ORDER = 10  # "large cells": order c >= 10 (Fig. 7's tail; the paper's large voids)
TAIL_MODELS = ("power_law", "truncated_power_law", "exponential", "lognormal")


def triangle_fraction(st: LoadStepCells) -> float:
    """Fraction of the cells that are triangles (c = 3): P(3) of Fig. 7."""
    pc = order_distribution(st.order)
    return float(pc["P"][pc["c"] == 3].sum()) if pc["c"].size else math.nan


def large_cell_area_fraction(st: LoadStepCells) -> float:
    """Share of the box area (sum of the cell areas) in cells of order c >= LARGE_ORDER."""
    total = float(np.sum(st.area))
    return float(np.sum(st.area[st.order >= LARGE_ORDER]) / total) if total > 0 else math.nan


def _ba_of_class(label: str) -> Callable[[LoadStepCells], float]:
    return lambda st: float(st.ba_by_order[label]["area_tensor"]) if label in st.ba_by_order else math.nan


def _prefers(model: str) -> Callable[[LoadStepCells], float]:
    return lambda st: float(st.tail["preferred"] == model)


@dataclass(frozen=True)
class Quantity:
    """An ensemble quantity: ``name`` (sweep.csv column, JSON key), ``label`` (tables, figures),
    ``section`` (the table it is shown in), and ``cell``: None for a load-step table column of
    the same name, else the function of a load step's cells that gives it; ``missing``: a
    column value that stands for "not measured" (read as nan)."""

    name: str
    label: str
    section: str
    cell: Callable[[LoadStepCells], float] | None = None
    missing: float | None = None  # a column value that means "not measured" (static: -1)


SECTIONS = {"packing": "void ratio and coordination (Figs. 2-4)",
            "cells": "cell order (Figs. 5-7)",
            "shape": "cell shape: <b/a> of the area tensor, all cells and per order class (Fig. 12)",
            "tail": "cell-volume tail v_c/v_g (Fig. 8): CSN power-law fit, share of runs preferring each model"}

QUANTITIES: tuple[Quantity, ...] = (
    Quantity("e", "e", "packing"),
    Quantity("e_union", "e_union", "packing"),
    Quantity("z", "z̄", "packing"),
    Quantity("z_without_rattlers", "z̄ (no rattlers)", "packing"),
    Quantity("equilibrated", "share equilibrated", "packing"),
    Quantity("static", "share static", "packing", missing=-1.0),  # -1: no hold test
    Quantity("z_pruned", "z̄ (cell graph)", "cells", lambda st: st.z),
    Quantity("c_mean", "c̄", "cells", lambda st: st.c_mean),
    Quantity("c_eq2", "2z̄/(z̄−2)", "cells", lambda st: float(mean_order_of_z(st.z))),
    Quantity("triangle_fraction", "P(c=3)", "cells", triangle_fraction),
    Quantity("large_cell_area", f"area share c≥{LARGE_ORDER}", "cells", large_cell_area_fraction),
    Quantity("aspect_ratio_mean", "⟨b/a⟩", "shape", lambda st: st.aspect_ratio_mean),
    Quantity("aspect_ratio_mean_c5", "⟨b/a⟩ c≥5", "shape", lambda st: st.aspect_ratio_mean_c5),
    *(Quantity(f"ba_{lab.replace('>=', 'ge').replace('-', '_')}",
               "c≥" + lab[2:] if lab.startswith(">=") else "c=" + lab.replace("-", "–"),
               "shape", _ba_of_class(lab)) for lab in ("3", "4", "5", "6", "7-9", ">=10")),
    Quantity("tail_alpha", "α", "tail", lambda st: st.tail["alpha"]),
    Quantity("tail_xmin", "x_min", "tail", lambda st: st.tail["xmin"]),
    Quantity("tail_n_tail", "n tail", "tail", lambda st: st.tail["n_tail"]),
    *(Quantity(f"tail_prefers_{m}", m.replace("_", " "), "tail", _prefers(m)) for m in TAIL_MODELS),
)
BY_NAME = {q.name: q for q in QUANTITIES}
CELL_QUANTITIES = tuple(q for q in QUANTITIES if q.cell is not None)


def cell_columns(cells: list[LoadStepCells], n_steps: int) -> dict[str, np.ndarray]:
    """The cell quantities of a run as load-step columns (n_steps,): nan where a load step has
    no cells (``cells`` in load-step order, as :func:`~taichi_dem.analysis.results.read_cells`)."""
    out = {q.name: np.full(n_steps, np.nan) for q in CELL_QUANTITIES}
    for st in cells:
        for q in CELL_QUANTITIES:
            out[q.name][st.load_step] = float(q.cell(st))
    return out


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
    """One run of a sweep: name, flattened config, load-step columns (sweep.csv: the load-step
    table and the cell quantities; floats, nan where empty)."""

    name: str
    config: dict
    table: dict[str, np.ndarray]
    base: dict = field(default_factory=dict)  # the sweep's base config, flattened

    def value(self, q: Quantity, i: int) -> float:
        """Quantity ``q`` at load step ``i`` (nan where the run does not have it)."""
        col = self.table.get(q.name)
        v = float(col[i]) if col is not None and i < len(col) else math.nan
        return math.nan if q.missing is not None and v == q.missing else v


def _float(text: str) -> float:
    if text in ("", "nan"):
        return math.nan
    if text in ("true", "false"):
        return float(text == "true")
    try:
        return float(text)
    except ValueError:
        return math.nan  # a text column (e.g. a rule name): not an ensemble quantity


def load_runs(sweep_dirs) -> list[RunData]:
    """The runs of one or more sweep directories with rows in their ``sweep.csv``, in manifest
    order; with several directories each name is prefixed with its directory's name."""
    dirs = [Path(d) for d in ([sweep_dirs] if isinstance(sweep_dirs, (str, Path)) else sweep_dirs)]
    out = []
    for root in dirs:
        manifest, table = root / MANIFEST, root / CSV_FILE
        for path in (manifest, table):
            if not path.is_file():
                raise FileNotFoundError(f"{root} is not a sweep directory: it has no {path.name} "
                                        "(taichi-dem sweep SWEEP.toml --out DIR writes one)")
        data = json.loads(manifest.read_text())
        base = flatten(data["base_config"])
        with open(table, newline="") as f:
            rows = list(csv.DictReader(f))
        by_run: dict[str, list[dict]] = {}
        for row in rows:
            by_run.setdefault(row["run"], []).append(row)
        prefix = f"{root.name}/" if len(dirs) > 1 else ""
        for entry in data["runs"]:
            got = by_run.get(entry["name"])
            if not got:
                continue
            cols = {k: np.array([_float(r[k]) for r in got]) for k in got[0] if k != "run"}
            out.append(RunData(prefix + entry["name"], {**base, **entry["overrides"]}, cols, base))
    if not out:
        raise FileNotFoundError(f"{', '.join(map(str, dirs))}: no run has a load step in "
                                f"{CSV_FILE} yet")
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


def compared(groups: list[Group], by: list[str] | None = None) -> list[tuple[Group, Group]]:
    """The pairs of groups whose differences are tabulated: all pairs when grouped ``by`` given
    keys or when there are two groups, else the pairs that differ in exactly one key."""
    pairs = list(combinations(groups, 2))
    if by is not None or len(groups) <= 2:
        return pairs
    return [(a, b) for a, b in pairs
            if sum(json.dumps(a.keys[k]) != json.dumps(b.keys[k]) for k in a.keys) == 1]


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
        return markdown_table(head, rows)
    widths = [max(len(h), *(len(r[j]) for r in rows)) if rows else len(h) for j, h in enumerate(head)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(head, widths))]
    return "\n".join(lines + ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]) + "\n"


def tables(groups: list[Group], markdown: bool = False, by: list[str] | None = None) -> str:
    """Every group's tables (one per section of :data:`SECTIONS`), then the difference tables
    of the :func:`compared` pairs (module docstring)."""
    per = {g.label: group_stats(g) for g in groups}
    title = "### " if markdown else ""
    parts = []
    for g in groups:
        names = ", ".join(r.name for r in g.runs)
        for sec, what in SECTIONS.items():
            qs = [q for q in QUANTITIES if q.section == sec]
            head = ["step", "P*", "runs"] + [q.label for q in qs]
            rows = [[str(s.index + 1), _num(s.P_star), str(s.runs)]
                    + [_cell(s.stats[q.name], s.runs) for q in qs] for s in per[g.label]]
            runs = f"{len(g.runs)} run{'s' if len(g.runs) != 1 else ''}"
            parts.append(f"{title}{g.label}, {what}: mean ± 95 % CI over {runs} "
                         f"({names})\n\n" + _render(head, rows, markdown))
    for a, b in compared(groups, by):
        for sec, what in SECTIONS.items():
            qs = [q for q in QUANTITIES if q.section == sec]
            head_d = ["step", "P*"] + [f"Δ{q.label}" for q in qs]
            rows = [[str(s.index + 1), _num(s.P_star)]
                    + [_num(d[q.name].diff) + (f" ± {_num(d[q.name].ci95, 2)}" if math.isfinite(
                        d[q.name].ci95) else "") + (" *" if d[q.name].flagged else "")
                       for q in qs]
                    for s, d in differences(per[a.label], per[b.label])]
            parts.append(f"{title}{b.label} − {a.label}, {what}: difference ± Welch 95 % CI "
                         "(* the interval excludes 0)\n\n" + _render(head_d, rows, markdown))
    return "\n".join(parts)


def _finite(v: float):
    return v if math.isfinite(v) else None


def json_lines(groups: list[Group], by: list[str] | None = None) -> list[str]:
    """One JSON object per group and load step, then per difference and load step."""
    per = {g.label: group_stats(g) for g in groups}
    out = []
    for g in groups:
        for s in per[g.label]:
            out.append(json.dumps({"group": g.label, "keys": g.keys, "load_step": s.index,
                                   "P_star": _finite(s.P_star), "p_ext": s.p_ext, "runs": s.runs,
                                   **{q: {k: _finite(float(v)) for k, v in vars(st).items()}
                                      for q, st in s.stats.items()}}))
    for a, b in compared(groups, by):
        for s, d in differences(per[a.label], per[b.label]):
            out.append(json.dumps({"difference": [b.label, a.label], "load_step": s.index,
                                   "P_star": _finite(s.P_star), "p_ext": s.p_ext,
                                   **{q: {"diff": _finite(x.diff), "ci95": _finite(x.ci95),
                                          "df": _finite(x.df), "flagged": x.flagged}
                                      for q, x in d.items()}}))
    return out


def ensemble_text(args, groups: list[Group] | None = None) -> str:
    """What ``taichi-dem ensemble`` prints for ``args`` (sweep_dirs, by, json, markdown, trends),
    the report aside; ``groups``: the runs already loaded and grouped."""
    groups = groups if groups is not None else group_runs(load_runs(args.sweep_dirs), args.by)
    if args.json:
        return "".join(line + "\n" for line in json_lines(groups, args.by))
    if args.trends:
        from taichi_dem.tools.trends import trends_markdown

        return trends_markdown(groups)
    if getattr(args, "effects", False):
        from taichi_dem.tools.effects import effects_text

        return effects_text(groups, groups[0].runs[0].base, markdown=args.markdown,
                            steps=getattr(args, "steps", False))
    return tables(groups, markdown=args.markdown, by=args.by)


def ensemble_command(args) -> int:
    """``taichi-dem ensemble DIR [DIR ...] [--by KEY ...] [--json] [--markdown] [--trends]
    [--effects] [--out REPORT.html]``."""
    groups = group_runs(load_runs(args.sweep_dirs), args.by)  # read once: tables and report
    print(ensemble_text(args, groups), end="")
    if args.out:
        from taichi_dem.tools.ensemble_report import write_report  # matplotlib: lazy

        print(f"wrote {write_report(groups, args.out, ', '.join(args.sweep_dirs))}")
    return 0
