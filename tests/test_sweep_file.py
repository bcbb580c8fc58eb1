"""The sweep file (tools/sweep.py): runs, names, precedence, and bad files refused before anything
is written (issue 11). No run is started here."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from taichi_dem import cli
from taichi_dem import config as config_mod
from taichi_dem.tools.sweep import SweepError, format_value, labels, load_sweep

BASE = """
[system]
n = 100
packing_fraction = 0.45
seed = 3
[loading]
P_star = [0.5, 1.0]
window = 500
[output]
snapshot_every = 2000
frame_every = 0
render = false
"""


def _files(tmp: Path, sweep: str, base: str = BASE) -> Path:
    (tmp / "base.toml").write_text(base)
    p = tmp / "sweep.toml"
    p.write_text(sweep)
    return p


def test_grid_set_where_precedence_and_names(tmp_path):
    p = _files(tmp_path, """
base = "base.toml"
[grid]
"physics.friction" = [0.5, 10.0]
system.seed = [1, 2]
[set]
"loading.window" = 400
"physics.kn" = 0.2
[[where]]
match = { "system.seed" = 1 }
set = { "output.render" = true, "loading.window" = 300 }
[[where]]
match = { "physics.friction" = 10.0, "system.seed" = 1 }
set = { "loading.window" = 200 }
""")
    sw = load_sweep(p)
    assert [r.name for r in sw.runs] == ["friction=0.5_seed=1", "friction=0.5_seed=2",
                                         "friction=10_seed=1", "friction=10_seed=2"]
    base = config_mod.load(tmp_path / "base.toml")
    by = {r.name: r for r in sw.runs}
    for r in sw.runs:
        mu, seed = r.grid["physics.friction"], r.grid["system.seed"]
        window = {(0.5, 1): 300, (10.0, 1): 200}.get((mu, seed), 400)  # base < set < grid < where
        expect = base.replace(physics={"friction": mu, "kn": 0.2}, system={"seed": seed},
                              loading={"window": window}, output={"render": seed == 1})
        assert r.config == expect, r.name
    # the [[where]] keys do not enter the name; every key the sweep sets is an override column
    assert by["friction=10_seed=1"].grid == {"physics.friction": 10.0, "system.seed": 1}
    assert sw.override_keys == ["physics.friction", "system.seed", "loading.window", "physics.kn",
                                "output.render"]


def test_cases_cross_the_grid_in_order(tmp_path):
    p = _files(tmp_path, """
base = "base.toml"
[grid]
system.seed = [1, 2]
"physics.friction" = [0.5, 10.0]
[set]
"physics.kn" = 0.2
[[case]]
name = "cap"
set = { "physics.min_separation_rule" = "cap", "physics.kn" = 0.3 }
[[case]]
name = "net"
set = { "physics.friction_bound" = "net" }
[[where]]
match = { "system.seed" = 1, "physics.friction_bound" = "net" }
set = { "output.render" = true }
""")
    sw = load_sweep(p)
    assert [r.name for r in sw.runs] == [f"{c}_seed={s}_friction={m}" for s in (1, 2) for m in ("0.5", "10")
                                         for c in ("cap", "net")]
    base = config_mod.load(tmp_path / "base.toml")
    for r in sw.runs:
        case = r.name.split("_")[0]
        seed, mu = r.grid["system.seed"], r.grid["physics.friction"]
        phys = {"friction": mu, "kn": 0.3 if case == "cap" else 0.2}  # base < set < case < grid
        phys.update({"min_separation_rule": "cap"} if case == "cap" else {"friction_bound": "net"})
        expect = base.replace(physics=phys, system={"seed": seed},
                              output={"render": seed == 1 and case == "net"})  # < where
        assert r.config == expect, r.name
    assert sw.override_keys == ["system.seed", "physics.friction", "physics.kn",
                                "physics.min_separation_rule", "physics.friction_bound", "output.render"]


def test_only_names_runs_of_the_sweep(tmp_path, capsys):
    from taichi_dem.tools.sweep_run import check_only

    p = _files(tmp_path, 'base = "base.toml"\n[grid]\n"system.seed" = [1, 2]\n')
    sw = load_sweep(p)
    assert check_only(sw, None) is None and check_only(sw, ["seed=2"]) == {"seed=2"}
    with pytest.raises(ValueError, match=r"--only \['seed=3'\]: not runs of .*\['seed=1', 'seed=2'\]"):
        check_only(sw, ["seed=3"])
    assert cli.main(["sweep", str(p), "--out", str(tmp_path / "out"), "--only", "seed=3"]) == 2
    assert "--only ['seed=3']" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_names_and_labels():
    assert format_value(10.0) == "10" and format_value(0.5) == "0.5" and format_value(1e-5) == "1e-05"
    assert format_value([0.02, 0.04]) == "0.02,0.04" and format_value(True) == "true"
    assert labels(["physics.friction", "system.seed"]) == {"physics.friction": "friction",
                                                           "system.seed": "seed"}
    # a shared last part: the whole dotted key
    assert labels(["a.x", "b.x", "c.y"]) == {"a.x": "a.x", "b.x": "b.x", "c.y": "y"}


BAD = {
    "unknown key": ('base = "base.toml"\n[grid]\n"physics.fricton" = [0.5]\n',
                    ["'physics.fricton' is not a config key", "physics.friction"]),
    "unknown table": ('base = "base.toml"\n[grid]\n"system.seed" = [1]\n[gird]\nx = 1\n',
                      ["unknown key(s) ['gird']"]),
    "wrong type": ('base = "base.toml"\n[grid]\n"physics.friction" = [0.5, "high"]\n',
                   ["run friction=high", "[physics] friction = 'high'", "must be a number"]),
    "out of range": ('base = "base.toml"\n[grid]\n"physics.friction" = [-1.0]\n',
                     ["run friction=-1", "must be >= 0"]),
    "empty list": ('base = "base.toml"\n[grid]\n"system.seed" = []\n',
                   ["[grid] system.seed = []", "non-empty list"]),
    "not a list": ('base = "base.toml"\n[grid]\n"system.seed" = 3\n', ["[grid] system.seed = 3"]),
    "missing base": ('[grid]\n"system.seed" = [1]\n', ["base = None"]),
    "base missing file": ('base = "nope.toml"\n[grid]\n"system.seed" = [1]\n', ["nope.toml", "does not exist"]),
    "duplicate names": ('base = "base.toml"\n[grid]\n"physics.friction" = [1, 1.0]\n',
                        ["two runs are named 'friction=1'"]),
    "where matches none": ('base = "base.toml"\n[grid]\n"system.seed" = [1]\n[[where]]\n'
                           'match = {"system.seed" = 7}\nset = {"output.render" = true}\n',
                           ["[[where]] #1", "matches no run"]),
    "where sets a grid key": ('base = "base.toml"\n[grid]\n"system.seed" = [1]\n[[where]]\n'
                              'match = {"system.seed" = 1}\nset = {"system.seed" = 2}\n',
                              ["['system.seed'] are [grid] keys"]),
    "set and grid": ('base = "base.toml"\n[grid]\n"system.seed" = [1]\n[set]\n"system.seed" = 2\n',
                     ["in both [set] and [grid]"]),
    "no grid": ('base = "base.toml"\n', ["[grid] is missing or empty"]),
    "case without name": ('base = "base.toml"\n[grid]\n"system.seed" = [1]\n[[case]]\n'
                          'set = {"physics.friction_bound" = "net"}\n', ["[[case]] #1", "`name`"]),
    "case name twice": ('base = "base.toml"\n[grid]\n"system.seed" = [1]\n[[case]]\nname = "a"\n'
                        'set = {}\n[[case]]\nname = "a"\nset = {}\n', ["[[case]] #2", "name = 'a'"]),
    "case sets a grid key": ('base = "base.toml"\n[grid]\n"system.seed" = [1]\n[[case]]\nname = "a"\n'
                             'set = {"system.seed" = 2}\n', ["['system.seed'] are [grid] keys"]),
    "case bad value": ('base = "base.toml"\n[grid]\n"system.seed" = [1]\n[[case]]\nname = "a"\n'
                       'set = {"physics.friction_bound" = "full"}\n', ["run a_seed=1", "friction_bound"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_sweep_file_refused_before_anything(case, tmp_path, capsys):
    text, needles = BAD[case]
    p = _files(tmp_path, text)
    out = tmp_path / "out"
    with pytest.raises(SweepError) as err:
        load_sweep(p)
    for needle in needles:
        assert needle in str(err.value), (case, str(err.value))
    assert cli.main(["sweep", str(p), "--out", str(out)]) == 2
    msg = capsys.readouterr().err
    assert msg.startswith("taichi-dem sweep: error:") and needles[0] in msg
    assert not out.exists()  # nothing written


def test_base_that_fails_validation(tmp_path, capsys):
    p = _files(tmp_path, 'base = "base.toml"\n[grid]\n"system.seed" = [1]\n',
               base=BASE.replace("packing_fraction = 0.45", "packing_fraction = 0.9"))
    assert cli.main(["sweep", str(p), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "base = 'base.toml' is not a valid config" in err and "packing_fraction = 0.9" in err
    assert not (tmp_path / "out").exists()


def test_dry_run_prints_runs_and_estimate_writes_nothing(tmp_path, capsys):
    p = _files(tmp_path, 'base = "base.toml"\n[grid]\n"physics.friction" = [0.5, 10.0]\n'
                         '"system.seed" = [1, 2, 3]\n')
    out = tmp_path / "out"
    assert cli.main(["sweep", str(p), "--out", str(out), "--dry-run", "--workers", "2"]) == 0
    text = capsys.readouterr().out
    assert "friction=10_seed=3" in text and "est. steps" in text
    assert "to do: 6 runs" in text and "on 2 workers" in text
    assert cli.main(["sweep", str(p), "--out", str(out), "--dry-run", "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["state"] for r in rows] == ["new"] * 6 and all(r["estimated_steps"] > 0 for r in rows)
    assert rows[-1]["grid"] == {"physics.friction": 10.0, "system.seed": 3}
    assert not out.exists()
