"""``taichi-dem study``: speed against error of the numerical knobs.

Every knob is varied **one at a time** from the defaults of ``config.py`` on the full oedometer
program at reduced N (fixed seed, mu = 0.5 and 10). Each setting is compared with a tight
**reference** run (smallest dt, largest DLVO cutoff, direct DLVO evaluation, slowest loading,
f64) at every load step: max over load steps of |e - e_ref|, |z - z_ref| (pruned graph, from
``cells.find_cells`` on the load-step snapshot), |c - c_ref|, |p - p_ref| / p_ext and the
total-variation distance of P(c). A change of dt or cutoff changes the chaotic trajectory, so the
**noise floor** is the seed-to-seed spread: max over load steps of |X(seed s) - X(seed 1)| at the
default settings, s = 2, 3 (the max over both). A setting run from seed 1 decorrelates from the
reference run from seed 1 after the first few load steps (chaos), so its error contains the same
~sqrt(2) sigma of chaotic spread as two seeds do; an error below the floor means "no measurable
systematic error". (The floor is measured at the default settings rather than at the reference
settings because a reference run costs ~10 default runs; the spread is a property of N and the
protocol, not of the step size.)

Micro errors (two-disc scenes, :class:`~taichi_dem.engine.simulation.Simulation` directly) versus
``numerics.dt_safety``: restitution against exp(-pi zeta / sqrt(1 - zeta^2)), adhesive equilibrium
overlap against F0 / k_n, energy drift per unit time without damping.

Settings run through :class:`taichi_dem.tools.executor.Executor` (the sweep's executor: a local
Dask cluster of ``workers`` single-threaded processes, default 2), each setting in a fresh child
process that initialises Taichi itself (1 thread). Output: ``DIR/study.csv``, ``DIR/study.json`` (one row per setting), ``DIR/*.png``
(Pareto plots, matplotlib Agg) and a summary table on stdout. ``--quick`` is a tiny version for
the test (N = 100, 2 load steps from a denser start, mu = 0.5, 2 settings per knob).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from taichi_dem.analysis.cells import find_cells
from taichi_dem.analysis.stats import order_distribution
from taichi_dem.config import Config
from taichi_dem.storage.reader import RunReader
from taichi_dem.tools.executor import Executor, call_in_process

R_DEFAULT = 5.0e-9

# knob -> (section, key, full values, quick values); values in the knob's natural unit
# (dlvo_cutoff in units of R). The defaults of config.py must be among the full values.
KNOBS = {
    "dt_safety": ("numerics", "dt_safety", [0.05, 0.1, 0.2, 0.4], [0.1, 0.4]),
    "dlvo_cutoff_R": ("physics", "dlvo_cutoff", [0.25, 0.5, 1.0, 2.0], [0.5, 1.0]),
    "dlvo_table": ("numerics", "dlvo_table", [0, 2048], [0, 2048]),
    "skin": ("numerics", "skin", [0.1, 0.2, 0.5], [0.2, 0.5]),
    "mass_scaling": ("physics", "mass_scaling", [1.0, 10.0, 100.0], [1.0, 10.0]),
    "max_inertial_number": ("controller", "max_inertial_number", [3e-4, 1e-3, 3e-3], [1e-3, 3e-3]),
    "gain": ("controller", "gain", [1.0, 2.0, 4.0], [2.0, 4.0]),
    "precision": ("numerics", "precision", ["f64", "f32"], ["f64", "f32"]),
}
SPEED_ONLY = {"skin"}  # the list skin changes no force: any difference is round-off chaos
# the reference: tightest value of each accuracy knob (full study / quick study)
REFERENCE = {"dt_safety": 0.05, "dlvo_cutoff_R": 2.0, "dlvo_table": 0, "max_inertial_number": 3e-4,
             "precision": "f64"}
REFERENCE_QUICK = {"dt_safety": 0.05, "dlvo_cutoff_R": 2.0, "dlvo_table": 0,
                   "max_inertial_number": 1e-3, "precision": "f64"}
NOISE_SEEDS = (2, 3)
# knobs whose effect does not depend on friction (speed-only skin, force-table and round-off
# accuracy): run at mu = 0.5 only, to fit the study in 30 minutes on 2 cores
MU_INDEPENDENT = {"skin", "dlvo_table", "precision"}
# also at mu = 0.5 only, to keep the full study under 30 minutes: mass scaling and servo gain
# (measured once at mu = 10 too, on a shared machine: mass 10/100 x1.13/x2.1 wall, gain 1/4
# x1.5/x1.3 wall, errors within 0.5-2.4x noise; see README)
MU05_ONLY = MU_INDEPENDENT | {"mass_scaling", "gain"}
MICRO_DT = [0.05, 0.1, 0.2, 0.4]

COLUMNS = ["name", "knob", "value", "is_default", "role", "mu", "seed", "n", "ok", "error",
           "wall_s", "run_wall_s", "total_steps", "particle_steps_per_s", "dt_s", "load_steps",
           "equilibrated", "err_e", "err_z", "err_c", "err_p", "tv_Pc", "noise_e", "noise_z",
           "noise_c", "noise_p", "noise_tv", "rel_e", "rel_z", "rel_c", "rel_p", "rel_tv",
           "err_e_late", "err_z_late", "noise_e_late", "noise_z_late", "rel_e_late", "rel_z_late",
           "micro_restitution_err", "micro_restitution_err_phase_mean", "micro_delta0_err", "micro_energy_drift_per_s"]


# ----------------------------------------------------------------------------- settings
def _default_value(knob: str):
    sec, key, _, _ = KNOBS[knob]
    v = getattr(getattr(Config(), sec), key)
    return v / R_DEFAULT if knob == "dlvo_cutoff_R" else v


def _overrides(values: dict) -> dict:
    """Config sections for a {knob: value} dict."""
    out: dict = {}
    for knob, v in values.items():
        sec, key, _, _ = KNOBS[knob]
        out.setdefault(sec, {})[key] = v * R_DEFAULT if knob == "dlvo_cutoff_R" else v
    return out


def base_config(n: int, mu: float, quick: bool, seed: int = 1):
    """The study's scene: the default config at N discs (no output, render off)."""
    cfg = Config().replace(
        system={"n": n, "seed": seed}, physics={"friction": mu},
        output={"render": False, "snapshot_every": 0, "frame_every": 0},
        backend={"arch": "cpu", "threads": 1},
        loading={"max_steps": 8_000_000})
    if quick:  # tiny: a denser start and two higher load steps so it equilibrates in seconds
        cfg = cfg.replace(system={"packing_fraction": 0.5},
                          loading={"P_star": [0.32, 0.64], "window": 500})
    return cfg


def settings(n: int, quick: bool, knobs=None) -> list[dict]:
    """One dict per run: name, knob, value, role, mu, seed, overrides; ``knobs`` (names of
    :data:`KNOBS`, default all) limits the knob rows (the reference, default and seed rows stay)."""
    bad = sorted(set(knobs or ()) - set(KNOBS))
    if bad:
        raise ValueError(f"study --knobs: unknown knob(s) {', '.join(bad)}; allowed: "
                         f"{', '.join(KNOBS)}")
    mus = [0.5] if quick else [0.5, 10.0]
    ref = REFERENCE_QUICK if quick else REFERENCE
    out = []
    for mu in mus:
        tag = f"mu{mu:g}"
        out.append(dict(name=f"{tag}/reference", knob="reference", value="", role="reference",
                        mu=mu, seed=1, over=_overrides(ref), n=n, quick=quick))
        out.append(dict(name=f"{tag}/default", knob="default", value="", role="default", mu=mu,
                        seed=1, over={}, n=n, quick=quick))
        for s in (NOISE_SEEDS[:1] if quick else NOISE_SEEDS):
            out.append(dict(name=f"{tag}/default_seed{s}", knob="seed", value=s, role="noise",
                            mu=mu, seed=s, over={}, n=n, quick=quick))
        for knob, (_, _, full, few) in KNOBS.items():
            if (mu != mus[0] and knob in MU05_ONLY) or (knobs and knob not in knobs):
                continue
            d = _default_value(knob)
            for v in (few if quick else full):
                if v == d:
                    continue  # the default row stands for it
                out.append(dict(name=f"{tag}/{knob}={v:g}" if not isinstance(v, str) else
                                f"{tag}/{knob}={v}", knob=knob, value=v, role="knob", mu=mu,
                                seed=1, over=_overrides({knob: v}), n=n, quick=quick))
    return out


def _cost_guess(s: dict) -> float:
    """Relative cost, to start the slowest runs first (load balance of the 2 workers)."""
    o = {k: v for sec in s["over"].values() for k, v in sec.items()}
    c = 0.1 / o.get("dt_safety", 0.1) * 1e-3 / o.get("max_inertial_number", 1e-3)
    c *= (1 + o.get("dlvo_cutoff", R_DEFAULT) / R_DEFAULT) / 2
    return c


# ----------------------------------------------------------------------------- one run
def _cell_stats(snap, radius):
    res = find_cells(snap.state.position, snap.state.box, snap.contacts.pairs, radius=radius)
    pc = order_distribution(res.order)
    return res.z, res.c_mean, {int(c): float(p) for c, p in zip(pc["c"], pc["P"])}


def run_setting(spec: dict) -> dict:
    """Run one setting of the oedometer program; returns its per-load-step measurements."""
    from taichi_dem.engine import backend   # imports Taichi: lazy
    from taichi_dem.protocol.oedometer import Oedometer

    cfg = base_config(spec["n"], spec["mu"], spec["quick"], spec["seed"])
    if spec["over"]:
        cfg = cfg.replace(**spec["over"])
    out = dict(name=spec["name"], knob=spec["knob"], value=spec["value"], role=spec["role"],
               mu=spec["mu"], seed=spec["seed"], n=spec["n"], ok=0, error="")
    backend.init_from_config(cfg)
    with tempfile.TemporaryDirectory(prefix="study_") as tmp:
        t0 = time.perf_counter()
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                job = Oedometer(cfg, tmp, mode="new", quiet=True, render=False)
                rows = job.run()
        except Exception as exc:  # a blow-up is a result of the study, not a crash of it
            out.update(error=f"{type(exc).__name__}: {exc}"[:300], wall_s=time.perf_counter() - t0)
            return out
        wall = time.perf_counter() - t0
        steps = int(sum(r["steps"] for r in rows))
        run_wall = float(sum(r["wall_s"] for r in rows))
        z, c, pc = [], [], []
        with RunReader(Path(tmp) / "run.h5") as reader:
            for i in range(len(rows)):
                zi, ci, pci = _cell_stats(reader.load_step_snapshot(i), cfg.physics.radius)
                z.append(zi), c.append(ci), pc.append(pci)
    out.update(ok=1, wall_s=wall, run_wall_s=run_wall, total_steps=steps,
               particle_steps_per_s=spec["n"] * steps / run_wall if run_wall > 0 else float("nan"),
               dt_s=job.model.dt, load_steps=len(rows),
               equilibrated=int(all(r["equilibrated"] for r in rows)),
               e=[float(r["e"]) for r in rows], p=[float(r["p"]) for r in rows],
               p_ext=[float(r["p_ext"]) for r in rows], z=z, c=c, Pc=pc)
    return out


# ----------------------------------------------------------------------------- micro errors
def micro_errors(dt_safety: float) -> dict:
    """Two-disc errors at one dt_safety: restitution, delta0, undamped energy drift per second."""
    from taichi_dem.engine import backend   # imports Taichi: lazy
    from taichi_dem.engine.simulation import Simulation, fresh_state

    backend.init("cpu", 1, "f64")
    quiet = dict(warn=lambda *a: None)
    R = R_DEFAULT
    box = np.array([20 * R, 20 * R])
    # restitution (DLVO and tangential off), 6 contact-onset phases within a step
    cfg = Config().replace(physics={"dlvo": False, "tangential": False},
                           numerics={"dt_safety": dt_safety})
    sim = Simulation(cfg, np.array([[5 * R, 10 * R], [8 * R, 10 * R]]), box, **quiet)
    md = sim.model
    zeta = md.cn / (2 * math.sqrt(md.mass / 2 * md.kn))
    e_an = math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    t_c = math.pi / math.sqrt(md.kn / (md.mass / 2)) / math.sqrt(1 - zeta**2)
    v0, worst, errs = 1e-4, 0.0, []
    for ph in np.arange(6) / 6:
        gap = 0.01 * R + ph * 2 * v0 * md.dt
        sim.set_state(fresh_state(np.array([[5 * R, 10 * R], [7 * R + gap, 10 * R]]), box,
                                  np.array([[v0, 0.0], [-v0, 0.0]])))
        sim.run(int((gap / (2 * v0) + 2 * t_c) / md.dt))
        v = sim.state().velocity
        errs.append((v[1, 0] - v[0, 0]) / (2 * v0) / e_an - 1)
        worst = max(worst, abs(errs[-1]))
    # adhesive equilibrium overlap (default model) after settling from touching
    cfg = Config().replace(numerics={"dt_safety": dt_safety})
    sim = Simulation(cfg, np.array([[5 * R, 10 * R], [7 * R, 10 * R]]), box, **quiet)
    md = sim.model
    sim.run(int(30 * 2 * (md.mass / 2) / md.cn / md.dt))  # 30 damping times
    st = sim.state()
    d = st.position[1] - st.position[0]
    d0_err = abs((2 * R - np.linalg.norm(d)) / md.delta0 - 1)
    # energy drift, undamped, direct DLVO: a pair released 0.3 R apart attracts and bounces
    cfg = Config().replace(physics={"cn": 0.0, "cs": 0.0, "tangential": False},
                           numerics={"dlvo_table": 0, "dt_safety": dt_safety})
    sim = Simulation(cfg, np.array([[5 * R, 10 * R], [7.3 * R, 10 * R]]), box, **quiet)
    md = sim.model

    def energy():
        from taichi_dem.engine.forces import dlvo_energy_np

        s = sim.state()
        ke = 0.5 * md.mass * float((s.velocity ** 2).sum())
        r = float(np.linalg.norm(s.position[1] - s.position[0]))
        h = r - 2 * R
        pe = float(dlvo_energy_np(h, md.vdw, md.edl, md.kappa, md.a_c, md.h_on, md.h_cut,
                                     md.min_separation_rule))
        return ke + pe + (0.5 * md.kn * h * h if h < 0 else 0.0)

    e0, T = energy(), 2e-5
    steps = max(1, int(round(T / md.dt)) // 40)
    dev = 0.0
    for _ in range(40):
        sim.run(steps)
        dev = max(dev, abs(energy() - e0))
    return dict(dt_safety=dt_safety, restitution_err=worst,
                restitution_err_phase_mean=float(abs(np.mean(errs))), delta0_err=float(d0_err),
                energy_drift_per_s=dev / abs(e0) / (40 * steps * md.dt), e_analytic=e_an)


def _failed(kind: str, arg, error: str) -> dict:
    """The row of a task that failed (the study goes on; the row says what failed)."""
    return dict(name=str(arg.get("name", arg)) if isinstance(arg, dict) else str(arg), ok=0,
                error=error[:300], dt_safety=arg if kind == "micro" else None)


def _worker(task):
    kind, arg = task
    try:
        return kind, (run_setting(arg) if kind == "run" else micro_errors(arg))
    except Exception as exc:  # keep the study going; the row says what failed
        return kind, _failed(kind, arg, f"{type(exc).__name__}: {exc}")


def study_task(task):
    """The executor's task: one setting in a fresh process (one ti.init per process; Taichi
    keys compiled template kernels by object identity, so Simulations of different settings in
    one process could share stale kernels)."""
    return call_in_process(_worker, task)


# ----------------------------------------------------------------------------- errors
def tv_distance(p: dict, q: dict) -> float:
    """Total-variation distance 0.5 sum |p(c) - q(c)| of two P(c) dicts."""
    keys = set(p) | set(q)
    return 0.5 * sum(abs(p.get(k, 0.0) - q.get(k, 0.0)) for k in keys)


def compare(run: dict, ref: dict) -> dict:
    """Max over load steps of the errors of ``run`` against ``ref`` (nan if either failed)."""
    nan = float("nan")
    if not run.get("ok") or not ref.get("ok"):
        return dict(e=nan, z=nan, c=nan, p=nan, tv=nan, e_late=nan, z_late=nan)
    k = min(len(run["e"]), len(ref["e"]))
    a = {q: np.asarray(run[q][:k]) for q in ("e", "z", "c", "p")}
    b = {q: np.asarray(ref[q][:k]) for q in ("e", "z", "c", "p")}
    pe = np.asarray(ref["p_ext"][:k])
    late = slice(k // 2, k)  # the denser half of the program (mechanically stable packings)
    return dict(e=float(np.max(np.abs(a["e"] - b["e"]))), z=float(np.max(np.abs(a["z"] - b["z"]))),
                e_late=float(np.max(np.abs(a["e"][late] - b["e"][late]))),
                z_late=float(np.max(np.abs(a["z"][late] - b["z"][late]))),
                c=float(np.nanmax(np.abs(a["c"] - b["c"]))),
                p=float(np.max(np.abs(a["p"] - b["p"]) / pe)),
                tv=float(max(tv_distance(x, y) for x, y in zip(run["Pc"][:k], ref["Pc"][:k]))))


def _write_partial(out: Path, runs: list[dict], micro: list[dict]) -> None:
    """study.csv / study.json with what has finished so far (errors where the refs are done)."""
    try:
        rows = [dict(r) for r in runs]
        _fill_errors(rows)
        write_tables(out, rows, micro, dict(partial=True, finished_runs=len(rows)))
    except Exception:  # partial output is a convenience; never stop the study for it
        pass


def _fill_errors(runs: list[dict]) -> None:
    for mu in sorted({r["mu"] for r in runs}):
        group = [r for r in runs if r["mu"] == mu]
        ref = next((r for r in group if r["role"] == "reference"), {})
        dflt = next((r for r in group if r["role"] == "default"), {})
        noises = [compare(r, dflt) for r in group if r["role"] == "noise"]
        noise = {q: float(np.nanmax([d[q] for d in noises])) if noises else float("nan")
                 for q in ("e", "z", "c", "p", "tv", "e_late", "z_late")}
        for r in group:
            err = compare(r, ref) if r["role"] != "reference" else dict(
                e=0.0, z=0.0, c=0.0, p=0.0, tv=0.0, e_late=0.0, z_late=0.0)
            for q, col in (("e", "e"), ("z", "z"), ("c", "c"), ("p", "p"), ("tv", "tv"),
                           ("e_late", "e_late"), ("z_late", "z_late")):
                r[f"err_{col}" if col != "tv" else "tv_Pc"] = err[q]
                r[f"noise_{col}"] = noise[q]
                r[f"rel_{col}"] = err[q] / noise[q] if noise[q] > 0 else float("nan")


# ----------------------------------------------------------------------------- output
def _csv_value(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    return v


def write_tables(out: Path, runs: list[dict], micro: list[dict], meta: dict) -> None:
    with open(out / "study.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in runs:
            w.writerow({c: _csv_value(r.get(c, "")) for c in COLUMNS})
    with open(out / "study.json", "w") as f:
        json.dump(dict(meta=meta, rows=[{c: r.get(c) for c in COLUMNS} for r in runs],
                       per_load_step={r["name"]: {q: r.get(q) for q in ("e", "z", "c", "p", "p_ext")}
                                      for r in runs if r.get("ok")},
                       micro=micro), f, indent=1, default=_json_default)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(type(o))


MARKERS = dict(dt_safety="o", dlvo_cutoff_R="s", dlvo_table="^", skin="v", mass_scaling="D",
               max_inertial_number="P", gain="X", precision="*", default="o", reference="h")


def plot(out: Path, runs: list[dict], micro: list[dict]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    for mu in sorted({r["mu"] for r in runs}):
        group = [r for r in runs if r["mu"] == mu and r.get("ok")]
        default = next((r for r in group if r["role"] == "default"), None)
        fig, axes = plt.subplots(2, 2, figsize=(11, 8.5))
        for row, (q, label) in enumerate((("e", "max |e - e_ref|"), ("z", "max |z - z_ref|"))):
            noise = next((r[f"noise_{q}"] for r in group), float("nan"))
            for col, (x, xl) in enumerate((("wall_s", "program wall time (s)"),
                                           ("particle_steps_per_s", "particle-steps / s"))):
                ax = axes[row, col]
                if math.isfinite(noise):
                    ax.axhspan(0, noise, color="0.85", label="noise floor (seeds)")
                for knob in KNOBS:
                    pts = [r for r in group if r["knob"] == knob] + ([default] if default else [])
                    pts = sorted(pts, key=lambda r: r[x])
                    ax.plot([r[x] for r in pts], [max(r[f"err_{q}"], 1e-6) for r in pts],
                            marker=MARKERS[knob], ls=":", label=knob)
                if default:
                    ax.plot(default[x], max(default[f"err_{q}"], 1e-6), "k*", ms=14, mfc="none",
                            label="default")
                ax.set_xscale("log")
                ax.set_yscale("log")
                ax.set_xlabel(xl)
                ax.set_ylabel(label)
                ax.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=7, ncol=2)
        fig.suptitle(f"speed vs error, one knob at a time from the defaults (mu = {mu:g}, "
                     f"N = {group[0]['n'] if group else '?'}); grey: seed-to-seed spread")
        fig.tight_layout()
        name = f"pareto_mu{mu:g}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files.append(name)
    good = [m for m in micro if "restitution_err" in m]
    if good:
        fig, ax = plt.subplots(figsize=(6, 4.5))
        dts = [m["dt_safety"] for m in good]
        ax.plot(dts, [m["restitution_err"] for m in good], "o-", label="restitution |e/e_an - 1|")
        ax.plot(dts, [max(m["delta0_err"], 1e-12) for m in good], "s-", label="|delta/delta0 - 1|")
        ax.plot(dts, [m["energy_drift_per_s"] * 1e-5 for m in good], "^-",
                label="energy drift |dE|/|E0| per 1e-5 s (undamped)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("numerics.dt_safety")
        ax.set_ylabel("relative error")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "micro.png", dpi=110)
        plt.close(fig)
        files.append("micro.png")
    return files


def _fmt(v, spec=".3g"):
    return format(v, spec) if isinstance(v, (int, float)) and math.isfinite(v) else "-"


def summary(runs: list[dict], micro: list[dict]) -> str:
    lines = []
    head = (f"{'mu':>4} {'setting':<28} {'wall s':>7} {'steps':>9} {'Mps/s':>6} {'err e':>8} "
            f"{'err z':>7} {'err c':>7} {'err p':>7} {'TV P(c)':>7} {'e/noise':>7} {'z/noise':>7} "
            f"{'e late':>7} {'z late':>7}")
    lines.append(head)
    for r in runs:
        if not r.get("ok"):
            lines.append(f"{r['mu']:>4g} {r['name'].split('/', 1)[1]:<28} FAILED: {r.get('error', '')[:80]}")
            continue
        lines.append(
            f"{r['mu']:>4g} {r['name'].split('/', 1)[1]:<28} {r['wall_s']:7.1f} {r['total_steps']:9d} "
            f"{r['particle_steps_per_s'] / 1e6:6.2f} {_fmt(r['err_e']):>8} {_fmt(r['err_z']):>7} "
            f"{_fmt(r['err_c']):>7} {_fmt(r['err_p']):>7} {_fmt(r['tv_Pc']):>7} "
            f"{_fmt(r['rel_e'], '.2f'):>7} {_fmt(r['rel_z'], '.2f'):>7} "
            f"{_fmt(r.get('err_e_late', float('nan'))):>7} {_fmt(r.get('err_z_late', float('nan'))):>7}")
    lines.append("")
    lines.append("defaults justified (error of the default relative to the seed noise floor; speed "
                 "relative to the tighter neighbour value):")
    for knob in KNOBS:
        d = _default_value(knob)
        for mu in sorted({r["mu"] for r in runs}):
            dflt = next((r for r in runs if r["mu"] == mu and r["role"] == "default"), None)
            alts = [r for r in runs if r["mu"] == mu and r["knob"] == knob and r.get("ok")]
            if not dflt or not dflt.get("ok"):
                continue
            parts = []
            for a in alts:
                sp = dflt["wall_s"] / a["wall_s"] if a["wall_s"] else float("nan")
                parts.append(f"{a['value']}: err_e {_fmt(a['err_e'])} ({_fmt(a['rel_e'], '.2f')}x noise), "
                             f"err_z {_fmt(a['err_z'])}, wall x{_fmt(1 / sp if sp else float('nan'), '.2f')}")
            lines.append(f"  {knob} = {d} (mu {mu:g}): default err_e {_fmt(dflt['err_e'])} "
                         f"({_fmt(dflt['rel_e'], '.2f')}x noise), err_z {_fmt(dflt['err_z'])} "
                         f"({_fmt(dflt['rel_z'], '.2f')}x noise); alternatives: " + "; ".join(parts))
    if micro:
        lines.append("")
        lines.append("micro (two discs) vs dt_safety: restitution err (max over 6 onset phases, "
                     "phase mean), delta0 err, undamped energy drift |dE|/|E0| per s")
        for m in micro:
            if "restitution_err" in m:
                lines.append(f"  dt_safety {m['dt_safety']:<5g} {m['restitution_err']:.2e} "
                             f"{m['restitution_err_phase_mean']:.2e} "
                             f"{m['delta0_err']:.2e} {m['energy_drift_per_s']:.3g}")
            else:
                lines.append(f"  dt_safety {m.get('dt_safety')}: FAILED {m.get('error')}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- command
def run_study(out_dir, n: int = 900, quick: bool = False, workers: int = 2, log=print,
              knobs=None) -> dict:
    specs = settings(n, quick, knobs)  # a bad knob name is refused before anything is written
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tasks = [("run", s) for s in sorted(specs, key=_cost_guess, reverse=True)]
    micro_dts = [0.1] if quick else MICRO_DT
    tasks += [("micro", d) for d in micro_dts]
    t0 = time.perf_counter()
    runs, micro = [], []
    items = {f"{kind}:{arg['name'] if kind == 'run' else arg}": (kind, arg) for kind, arg in tasks}
    with Executor(workers=workers) as ex:
        for done in ex.map(study_task, items):
            kind, res = done.result if done.error is None else (
                items[done.key][0], _failed(*items[done.key], done.error))
            if kind == "run":
                runs.append(res)
                log(f"[{time.perf_counter() - t0:7.1f} s] {res['name']}: "
                    + (f"{res['wall_s']:.1f} s, {res['total_steps']} steps" if res.get("ok")
                       else f"FAILED {res.get('error')}"), flush=True)
            else:
                micro.append(res)
            _write_partial(out, runs, micro)
    order = {s["name"]: i for i, s in enumerate(specs)}
    runs.sort(key=lambda r: order[r["name"]])
    micro.sort(key=lambda m: m.get("dt_safety") or 0)
    by_dt = {m["dt_safety"]: m for m in micro if "restitution_err" in m}
    for r in runs:
        r["is_default"] = int(r["role"] == "default")
        if r["role"] == "default" or r["knob"] == "dt_safety":
            m = by_dt.get(_default_value("dt_safety") if r["role"] == "default" else r["value"])
            if m:
                r.update(micro_restitution_err=m["restitution_err"],
                         micro_restitution_err_phase_mean=m["restitution_err_phase_mean"],
                         micro_delta0_err=m["delta0_err"],
                         micro_energy_drift_per_s=m["energy_drift_per_s"])
    _fill_errors(runs)
    wall = time.perf_counter() - t0
    meta = dict(n=n, quick=quick, workers=workers, study_wall_s=wall, cpu_count=os.cpu_count(),
                reference=REFERENCE_QUICK if quick else REFERENCE,
                noise="max over seeds of |X(default, seed s) - X(default, seed 1)|",
                noise_seeds=list(NOISE_SEEDS[:1] if quick else NOISE_SEEDS),
                knobs={k: (v[3] if quick else v[2]) for k, v in KNOBS.items()
                       if not knobs or k in knobs},
                defaults={k: _default_value(k) for k in KNOBS})
    write_tables(out, runs, micro, meta)
    files = plot(out, runs, micro)
    text = summary(runs, micro)
    (out / "summary.txt").write_text(text + f"\n\nstudy wall time {wall:.1f} s\n")
    log(text)
    log(f"study wall time {wall:.1f} s ({len(runs)} runs, {workers} workers); wrote "
        f"{out / 'study.csv'}, {out / 'study.json'}, " + ", ".join(files))
    return dict(runs=runs, micro=micro, meta=meta)


def study_command(args) -> int:
    n = args.n
    if args.quick and n == 900:
        n = 100
    try:
        res = run_study(args.out, n=n, quick=args.quick, workers=args.workers, knobs=args.knobs)
    except ValueError as exc:
        print(f"taichi-dem study: {exc}", file=sys.stderr)
        return 2
    return 0 if all(r.get("ok") for r in res["runs"]) else 1
