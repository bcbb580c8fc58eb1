"""The sweep file of ``taichi-dem sweep``: its runs, their names and their configs (docs/sweeps.md).

A sweep file is TOML::

    base = "quick.toml"                  # a scene config, relative to the sweep file
    [grid]                               # dotted config keys -> lists: the Cartesian product
    "physics.friction" = [0.5, 10.0]
    "system.seed" = [1, 2, 3]
    [set]                                # optional: fixed overrides of every run
    "loading.max_steps" = 2000000
    [[case]]                             # optional, repeatable: named variants, each crossed
    name = "cap"                         # with the whole grid
    set = { "physics.min_separation_rule" = "cap" }
    [[where]]                            # optional, repeatable: overrides of the runs that match
    match = { "system.seed" = 1 }
    set = { "output.render" = true }
    [cluster]                            # optional: a Slurm cluster (tools/executor.py)
    kind = "slurm"

Keys may also be written as TOML dotted keys (``physics.friction = [...]``). Precedence, lowest
first: base < ``[set]`` < ``[[case]]`` < ``[grid]`` < ``[[where]]`` (a ``[[where]]`` is matched
against the config after base, ``[set]``, the case and ``[grid]``; later ``[[where]]`` tables
win over earlier ones). ``[set]``, ``[[case]]`` and ``[[where]]`` may not set a ``[grid]`` key:
the run's name, built from its case name and grid values only (``cap_friction=10_seed=2``: the
key's last part, the whole dotted key where two grid keys share it), must say what the run is.
A ``[[case]]`` is a set of overrides that is not a Cartesian product (e.g. one modelling option
changed at a time, against the default in another sweep); the runs are the grid's combinations
in order, each run once per case.

Everything is checked by :func:`load_sweep` before anything is written or started: the file's
tables and keys, every value of every combination through the normal config validation (errors
name the run, the key, the value and what is allowed), duplicate run names, a ``[[where]]`` that
matches no run, the ``[cluster]`` table.
"""

from __future__ import annotations

import difflib
import itertools
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from taichi_dem import config as config_mod
from taichi_dem.config import Config, ConfigError
from taichi_dem.storage.attrs import flatten
from taichi_dem.tools.executor import check_cluster

TABLES = {"base": "the scene config the runs start from (path relative to the sweep file)",
          "grid": "dotted config keys -> lists of values (Cartesian product)",
          "set": "dotted config keys -> values set in every run",
          "case": "array of tables {name = \"...\", set = {key = value}}: variants x the grid",
          "where": "array of tables {match = {key = value}, set = {key = value}}",
          "cluster": "a Slurm cluster for the runs (kind = \"slurm\")"}
NAME_OK = re.compile(r"^[A-Za-z0-9._+,=-]+$")


class SweepError(ValueError):
    """A sweep file is malformed or one of its runs has a bad config."""


@dataclass(frozen=True)
class Run:
    """One run of a sweep: its name (from its grid values), the grid values themselves
    (dotted key -> value) and its validated config."""

    name: str
    grid: dict[str, Any]
    config: Config


@dataclass(frozen=True)
class Sweep:
    """A loaded, validated sweep file (module docstring)."""

    path: Path
    text: str
    base_path: Path
    base_text: str
    base: Config
    grid: dict[str, list]
    set: dict[str, Any]
    where: list[dict]
    cluster: dict | None
    cases: list[dict] = field(default_factory=list)
    runs: list[Run] = field(default_factory=list)

    @property
    def override_keys(self) -> list[str]:
        """Every dotted key the sweep sets: grid keys, then [set], [[case]] and [[where]] keys."""
        keys = list(self.grid) + list(self.set)
        keys += [k for c in self.cases for k in c["set"]]
        keys += [k for w in self.where for k in w["set"]]
        return list(dict.fromkeys(keys))


def config_keys() -> list[str]:
    """Every dotted config key (``section.key``)."""
    return sorted(flatten(Config().to_dict()))


def _dotted(table: dict, prefix: str = "") -> dict[str, Any]:
    """{"physics": {"friction": 1}} and {"physics.friction": 1} -> {"physics.friction": 1}."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update(_dotted(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


def _check_keys(keys, where: str, known: list[str]) -> None:
    for key in keys:
        if key not in known:
            near = difflib.get_close_matches(key, known, n=3)
            raise SweepError(f"{where}: {key!r} is not a config key"
                             + (f" (did you mean {', '.join(near)}?)" if near else "")
                             + "; keys are section.key as in the scene TOML, e.g. physics.friction")


def format_value(value: Any) -> str:
    """A value as it appears in a run name: 10.0 -> "10", 0.5 -> "0.5", [1, 2] -> "1,2"."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return str(int(value)) if value.is_integer() and abs(value) < 1e15 else repr(value)
    if isinstance(value, (list, tuple)):
        return ",".join(format_value(v) for v in value)
    return str(value)


def labels(grid_keys: list[str]) -> dict[str, str]:
    """Grid key -> its label in run names: the last part, unless two keys share it."""
    last = [k.rsplit(".", 1)[-1] for k in grid_keys]
    return {k: lab if last.count(lab) == 1 else k for k, lab in zip(grid_keys, last)}


def run_name(grid: dict[str, Any], label_of: dict[str, str]) -> str:
    """``friction=10_seed=2``: ``label_of[key]=value`` joined by ``_``, in grid order."""
    return "_".join(f"{label_of[k]}={format_value(v)}" for k, v in grid.items())


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    return a == b


def _nested(flat: dict[str, Any]) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for key, value in flat.items():
        section, name = key.split(".", 1)
        out.setdefault(section, {})[name] = list(value) if isinstance(value, tuple) else value
    return out


def _tables(raw: Any, where: str, table: str, keys: dict[str, type], form: str) -> list[tuple[str, dict]]:
    """(its place in messages, the table) for each table of the array ``[[table]]``, each with
    exactly ``keys`` of the given types."""
    if not isinstance(raw, list) or not all(isinstance(t, dict) for t in raw):
        raise SweepError(f"{where}: [[{table}]] must be an array of tables {form}")
    out = []
    for i, t in enumerate(raw, 1):
        at = f"{where}: [[{table}]] #{i}"
        extra = sorted(set(t) - set(keys))
        if extra or not all(isinstance(t.get(k), kind) for k, kind in keys.items()):
            raise SweepError(f"{at}: must hold exactly " + " and ".join(
                f"a `{k}` ({'a string' if kind is str else 'a table'})" for k, kind in keys.items())
                + (f" (unknown {extra})" if extra else ""))
        out.append((at, t))
    return out


def _no_grid_keys(sets: dict, at: str, grid: dict, who: str) -> None:
    clash = sorted(set(sets) & set(grid))
    if clash:
        raise SweepError(f"{at} set: {clash} are [grid] keys (they make the run names); "
                         f"{who} may set only other keys")


def _parse_cases(raw: Any, where: str, known: list[str], grid: dict) -> list[dict]:
    out, names = [], set()
    for at, c in _tables(raw, where, "case", {"name": str, "set": dict},
                         '{name = "...", set = {key = value}}'):
        if not NAME_OK.match(c["name"]) or "=" in c["name"] or c["name"] in names:
            raise SweepError(f"{at}: name = {c['name']!r}: give a new name of letters, digits "
                             "and . _ + , - (it starts the run names)")
        names.add(c["name"])
        sets = _dotted(c["set"])
        _check_keys(sets, f"{at} set", known)
        _no_grid_keys(sets, at, grid, "a case")
        out.append({"name": c["name"], "set": sets})
    return out


def _parse_where(raw: Any, where: str, known: list[str], grid: dict) -> list[dict]:
    out = []
    for at, w in _tables(raw, where, "where", {"match": dict, "set": dict},
                         "{match = {key = value}, set = {key = value}}"):
        match, sets = _dotted(w["match"]), _dotted(w["set"])
        if not match or not sets:
            raise SweepError(f"{at}: `match` and `set` may not be empty")
        _check_keys(match, f"{at} match", known)
        _check_keys(sets, f"{at} set", known)
        _no_grid_keys(sets, at, grid, "[[where]]")
        out.append({"match": match, "set": sets})
    return out


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file (module docstring); SweepError / FileNotFoundError."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"sweep file {str(path)!r} does not exist")
    text = path.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: not valid TOML: {exc}") from None
    unknown = sorted(set(data) - set(TABLES))
    if unknown:
        raise SweepError(f"{path}: unknown key(s) {unknown}; a sweep file holds "
                         + "; ".join(f"{k}: {v}" for k, v in TABLES.items()))
    if not isinstance(data.get("base"), str):
        raise SweepError(f"{path}: base = {data.get('base')!r}: give the scene config, "
                         'e.g. base = "quick.toml" (relative to the sweep file)')
    base_path = (path.parent / data["base"]).resolve()
    try:
        base = config_mod.load(base_path)
    except FileNotFoundError:
        raise SweepError(f"{path}: base = {data['base']!r}: {base_path} does not exist") from None
    except ConfigError as exc:
        raise SweepError(f"{path}: base = {data['base']!r} is not a valid config: {exc}") from None
    known = config_keys()
    for table in ("grid", "set", "cluster"):
        if not isinstance(data.get(table, {}), dict):
            raise SweepError(f"{path}: {table} must be a table ([{table}])")
    grid = _dotted(data.get("grid", {}))
    if not grid:
        raise SweepError(f"{path}: [grid] is missing or empty: give at least one key, e.g. "
                         '"system.seed" = [1, 2, 3]')
    _check_keys(grid, f"{path}: [grid]", known)
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise SweepError(f"{path}: [grid] {key} = {values!r}: must be a non-empty list of "
                             "values (one run per value)")
    sets = _dotted(data.get("set", {}))
    _check_keys(sets, f"{path}: [set]", known)
    clash = sorted(set(sets) & set(grid))
    if clash:
        raise SweepError(f"{path}: {clash} are in both [set] and [grid]; give each key once")
    where = _parse_where(data.get("where", []), str(path), known, grid)
    cases = _parse_cases(data.get("case", []), str(path), known, grid)
    cluster = data.get("cluster")
    if cluster is not None:
        cluster = check_cluster(cluster, str(path))
    sweep = Sweep(path=path, text=text, base_path=base_path, base_text=base_path.read_text(),
                  base=base, grid=grid, set=sets, where=where, cluster=cluster, cases=cases)
    sweep.runs.extend(_expand(sweep))
    return sweep


def _expand(sweep: Sweep) -> list[Run]:
    """Every combination of the grid, named, with its config validated (module docstring)."""
    label_of = labels(list(sweep.grid))
    base = flatten(sweep.base.to_dict())
    runs: dict[str, Run] = {}
    matched = [0] * len(sweep.where)
    for combo, case in itertools.product(itertools.product(*sweep.grid.values()),
                                         sweep.cases or [{"name": "", "set": {}}]):
        values = dict(zip(sweep.grid, combo))
        name = "_".join(filter(None, (case["name"], run_name(values, label_of))))
        if not NAME_OK.match(name):
            raise SweepError(f"{sweep.path}: run name {name!r} (from {values}) may hold only "
                             "letters, digits and . _ + , = -: use other values")
        if name in runs:
            raise SweepError(f"{sweep.path}: two runs are named {name!r}: {runs[name].grid} and "
                             f"{values}; give distinct values")
        flat = {**base, **sweep.set, **case["set"], **values}
        for i, w in enumerate(sweep.where):
            if all(_same(flat[k], v) for k, v in w["match"].items()):
                flat.update(w["set"])
                matched[i] += 1
        try:
            cfg = config_mod.from_dict(_nested(flat))
        except ConfigError as exc:
            over = {k: flat[k] for k in sweep.override_keys}
            raise SweepError(f"{sweep.path}: run {name}: {exc} (base {sweep.base_path.name} "
                             f"with {over})") from None
        runs[name] = Run(name=name, grid=values, config=cfg)
    for i, n in enumerate(matched):
        if n == 0:
            raise SweepError(f"{sweep.path}: [[where]] #{i + 1} match = {sweep.where[i]['match']} "
                             "matches no run of the grid")
    return list(runs.values())


def run_toml(sweep: Sweep, run: Run) -> str:
    """The config file of a run (its full config, with where it comes from)."""
    over = ", ".join(f"{k} = {format_value(flatten(run.config.to_dict())[k])}"
                     for k in sweep.override_keys)
    return (f"# run {run.name} of the sweep {sweep.path}: base {sweep.base_path} with {over}\n"
            + run.config.to_toml())
