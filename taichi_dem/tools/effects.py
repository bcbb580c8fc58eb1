"""``taichi-dem ensemble DIR --effects``: each one-key change in units of the seed scatter.

A sensitivity study varies one config key at a time (a modelling reading, the loading rate, the
friction) over several seeds. For every two groups that differ in exactly one key
(:func:`~taichi_dem.tools.ensemble.compared`), the reference A is the group that keeps the sweep's
base value of that key (the default reading; for two non-default values, the first group), and
per load step and quantity of :data:`EFFECT_QUANTITIES` the effect of the change is

    d = (mean_B - mean_A) / s,    s = sqrt((s_A^2 + s_B^2) / 2)

(the standardised mean difference, s the pooled sample standard deviation of the seeds: |d| = 1
is a change as large as the sample-to-sample scatter), flagged (``*``) where the Welch 95 %
interval of the difference excludes zero (:func:`~taichi_dem.tools.ensemble.welch`). d is nan
where a group has fewer than two finite values or no scatter.

Output: a summary table (one row per change, one column per quantity: the mean of d over the
load steps, its lowest and highest value, and in how many load steps the change is flagged: the
flags are the test; with few seeds a single d is noisy, its mean over seven load steps less so); with ``--steps``, then one table per change with d at every load step.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from taichi_dem.tools.ensemble import (BY_NAME, Group, Stat, StepStats, compared, group_stats,
                                       welch, _render)

# e, e_union, z, triangles, <b/a> overall and per order class, tail exponent (the list)
EFFECT_QUANTITIES = ("e", "e_union", "z", "triangle_fraction", "aspect_ratio_mean", "ba_3", "ba_4",
                     "ba_5", "ba_6", "ba_7_9", "ba_ge10", "tail_alpha")


@dataclass(frozen=True)
class Effect:
    """B - A at one load step: diff (the difference of the means), scatter (pooled std s),
    d = diff / s (nan without scatter), flagged (Welch 95 % interval excludes 0)."""

    diff: float
    scatter: float
    d: float
    flagged: bool


def effect(a: Stat, b: Stat) -> Effect:
    """The effect of going from group A to group B at one load step (module docstring)."""
    w = welch(a, b)
    s = math.sqrt((a.std**2 + b.std**2) / 2) if a.n >= 2 and b.n >= 2 else math.nan
    d = w.diff / s if math.isfinite(s) and s > 0 else math.nan
    return Effect(w.diff, s, d, w.flagged)


@dataclass
class Change:
    """One key changed: ``key``, its values in A and B, the groups, the per load step effects
    ``steps``: (StepStats of A, {quantity: Effect}) over the load steps both have."""

    key: str
    a: Group
    b: Group
    steps: list[tuple[StepStats, dict[str, Effect]]]

    def label(self, base: dict) -> str:
        """'key: A → B', then the other keys that are not at their ``base`` value."""
        rest = {k: v for k, v in self.a.keys.items()
                if k != self.key and (k not in base or json.dumps(v) != json.dumps(base[k]))}
        at = ", ".join(f"{k.split('.')[-1]}={json.dumps(v)}" for k, v in rest.items())
        name = self.key.split(".")[-1]
        return (f"{name}: {json.dumps(self.a.keys[self.key])} → {json.dumps(self.b.keys[self.key])}"
                + (f" ({at})" if at else ""))


def changes(groups: list[Group], base: dict) -> list[Change]:
    """The one-key changes between ``groups`` (module docstring); ``base``: the flattened base
    config of the sweep, whose value of the changed key marks the reference group."""
    per = {g.label: group_stats(g) for g in groups}
    out = []
    for a, b in compared(groups):
        diff = [k for k in a.keys if json.dumps(a.keys[k]) != json.dumps(b.keys[k])]
        if len(diff) != 1:
            continue
        key = diff[0]
        if key in base and json.dumps(b.keys[key]) == json.dumps(base[key]):
            a, b = b, a  # A keeps the base value
        steps = []
        for sa, sb in zip(per[a.label], per[b.label]):
            if sa.p_ext != sb.p_ext:
                break
            steps.append((sa, {q: effect(sa.stats[q], sb.stats[q]) for q in EFFECT_QUANTITIES}))
        out.append(Change(key, a, b, steps))
    # the base reading's changes first, grouped by the key changed
    return sorted(out, key=lambda c: (c.key, json.dumps(c.b.keys[c.key]), c.label(base)))


def _d(v: float) -> str:
    return f"{v:+.2f}" if math.isfinite(v) else "–"


def summary(c: Change, q: str) -> str:
    """'d̄ [lowest, highest] (k/n)': the mean of d over the load steps, its range, and the number
    of load steps flagged out of those compared."""
    d = [e[q].d for _, e in c.steps if math.isfinite(e[q].d)]
    flagged = sum(e[q].flagged for _, e in c.steps)
    if not d:
        return "–"
    return f"{_d(sum(d) / len(d))} [{_d(min(d))}, {_d(max(d))}] ({flagged}/{len(c.steps)})"


def effects_text(groups: list[Group], base: dict, markdown: bool = False,
                 steps: bool = False) -> str:
    """The summary table and, with ``steps``, the per-change tables (module docstring)."""
    found = changes(groups, base)
    if not found:
        return ("no two groups differ in exactly one key: an effects table needs a sweep that "
                "changes one key at a time (e.g. [[case]] tables against a default case)\n")
    title = "### " if markdown else ""
    labels = [BY_NAME[q].label for q in EFFECT_QUANTITIES]
    n_seeds = sorted({len(g.runs) for c in found for g in (c.a, c.b)})
    head = ["change", "seeds"] + labels
    rows = [[c.label(base), f"{len(c.a.runs)}/{len(c.b.runs)}"] + [summary(c, q) for q in EFFECT_QUANTITIES]
            for c in found]
    parts = [f"{title}Effects in units of the seed scatter: d = Δmean / s, its mean over the "
             f"load steps [lowest, highest], and (k/n) the load steps where the Welch 95 % "
             f"interval of Δ excludes 0 ({'/'.join(map(str, n_seeds))} seed{'s' if n_seeds != [1] else ''} per "
             "group; the other keys at the base config's values unless the row names them)\n\n"
             + _render(head, rows, markdown)]
    for c in found if steps else ():
        rows = [[str(s.index + 1), f"{s.P_star:.4g}"]
                + [_d(e[q].d) + (" *" if e[q].flagged else "") for q in EFFECT_QUANTITIES]
                for s, e in c.steps]
        parts.append(f"{title}{c.label(base)}: d per load step (* flagged)\n\n"
                     + _render(["step", "P*"] + labels, rows, markdown))
    return "\n".join(parts)
