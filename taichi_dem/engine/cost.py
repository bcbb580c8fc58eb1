"""The measured cost of a step, per step kernel and CPU thread count, and the kernel choice.

Wall seconds per step of a scene of N discs with P listed pairs, for one (kernel, threads):

    t = overhead + per_disc N + per_pair P

``overhead`` holds what does not grow with the scene (kernel launches, barriers, the Python of a
neighbour-list rebuild); ``per_disc`` the kicks, drifts, gathers and the binning of a rebuild;
``per_pair`` the pair loop, the stress sums and the list build. Rebuilds and the servo are in it
at the rates of the scenes it was fitted on: ``taichi-dem bench --calibrate`` times both bench
scenes (the dense relaxed packing, ~2.5 listed pairs per disc, and the loose start of an
oedometer run, ~1) at several N for every kernel and thread count and fits the three
coefficients by least squares on the relative error (:func:`fit`). :data:`DEFAULT` is such a
fit, made on the project's development machine (2 vCPUs, named in its ``measured_on``, which the
estimate prints); a calibration file written by ``bench --calibrate`` (:func:`default_path`)
replaces it on the machine that wrote it (:func:`load`).

``backend.kernel = "auto"`` (:func:`step_kernel`) follows the machine's model (the calibration
file if there is one, else DEFAULT; :func:`auto_kernel`): on a CPU, the serial kernel unless the
persistent kernel (on >= 2 threads) or the parallel kernel is predicted at least
:data:`AUTO_MARGIN` times faster at a dense packing's listed pairs and no slower at a loose
one's, from :data:`AUTO_MIN_N` discs or the smallest N the model was fitted on, whichever is
larger; another arch -> parallel.
The kernels give bitwise the same results on the CPU, so the choice changes the speed only.

No Taichi here: the protocol's run-time estimate imports this module.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

KERNELS = ("serial", "parallel", "persistent")

# Listed pairs per disc (neighbour list, r_list = 2R + h_cut + skin), default physics, measured:
# ~1 in the loose compaction at the start of an oedometer run (the loose bench scene; 0.9 -> 1.3
# in a 60-disc run), ~2.5 in a dense packing (the dense bench scene: 22,900 pairs for 9000 discs).
PAIRS_PER_DISC = {"loose": 1.0, "dense": 2.5}


@dataclass(frozen=True)
class StepCost:
    """Seconds per step = overhead_s + per_disc_s N + per_pair_s P."""

    overhead_s: float  # s per step
    per_disc_s: float  # s per disc and step
    per_pair_s: float  # s per listed pair and step

    def seconds(self, n: float, pairs: float) -> float:
        return self.overhead_s + self.per_disc_s * n + self.per_pair_s * pairs


@dataclass(frozen=True)
class CostModel:
    """StepCost per (kernel, threads) on one machine (``measured_on`` says which)."""

    costs: dict  # (kernel, threads) -> StepCost
    measured_on: str
    fitted_n: tuple[int, int] | None = None  # smallest and largest N of the rows fitted (discs)

    def step_cost(self, kernel: str, threads: int) -> tuple[StepCost, int] | None:
        """The cost of ``kernel`` on ``threads`` threads, or of the largest measured thread count
        below it (returned with it); None if the kernel was never measured on <= threads."""
        have = [t for (k, t) in self.costs if k == kernel and t <= threads]
        if not have:
            return None
        best = max(have)
        return self.costs[(kernel, best)], best

    def to_json(self) -> dict:
        return {"measured_on": self.measured_on,
                "fitted_n": list(self.fitted_n) if self.fitted_n else None,
                "costs": [{"kernel": k, "threads": t, **asdict(c)}
                          for (k, t), c in sorted(self.costs.items())]}

    @staticmethod
    def from_json(data: dict, source: str = "cost model") -> "CostModel":
        try:
            costs = {(str(c["kernel"]), int(c["threads"])):
                     StepCost(float(c["overhead_s"]), float(c["per_disc_s"]), float(c["per_pair_s"]))
                     for c in data["costs"]}
            measured_on = str(data["measured_on"])
            fitted = data.get("fitted_n")  # absent in files of before 2026-12-17
            fitted_n = (int(fitted[0]), int(fitted[1])) if fitted is not None else None
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{source}: not a step cost model ({exc!r}); rewrite it with "
                             "`taichi-dem bench --calibrate`") from None
        for (k, t), c in costs.items():
            if k not in KERNELS or t < 1 or min(c.overhead_s, c.per_disc_s, c.per_pair_s) < 0:
                raise ValueError(f"{source}: bad entry kernel = {k!r}, threads = {t}, {c}: "
                                 f"kernels {KERNELS}, threads >= 1, coefficients >= 0")
        return CostModel(costs, measured_on, fitted_n)


# `taichi-dem bench --calibrate FILE --threads 1 2 --kernel all --steps 1000 --relax 10000` on the
# development machine (the 2-vCPU AMD EPYC guest), 2026-12-22 08:23-08:35 UTC at c351de1, nothing
# else running (72 rows, both scenes, N = 60 ... 64,000:
# results/bench/calibrate-2026-12-22-c351de1.jsonl), rounded to 3 digits. Its timings scatter
# by +-20-30 % between runs minutes apart. (Before: the fit of the Xeon host of 2026-12-17,
# N = 250 ... 64,000, made before the persistent kernel's pair loop scaled; under it auto took
# the serial kernel at every N.)
DEFAULT = CostModel({
    ("serial", 1): StepCost(5.34e-7, 1.51e-8, 9.12e-9),
    ("serial", 2): StepCost(5.58e-7, 1.61e-8, 8.99e-9),
    ("parallel", 1): StepCost(1.16e-4, 4.67e-8, 7.25e-9),
    ("parallel", 2): StepCost(1.47e-4, 2.21e-8, 7.01e-9),
    ("persistent", 1): StepCost(9.97e-7, 1.55e-8, 8.97e-9),
    ("persistent", 2): StepCost(2.13e-6, 1.52e-8, 3.40e-9),
}, measured_on=("AMD EPYC, 2 CPUs, 2026-12-22 (the shipped fit of the development machine; "
                "`taichi-dem bench --calibrate` fits this one)"),
    fitted_n=(60, 64000))

# A kernel other than the serial one is chosen by auto only if predicted this many times faster
# at a dense packing (and no slower at a loose one, :func:`auto_kernel`): the fit's timings
# scatter by +-20-30 % (above), and a smaller predicted gain is not a gain.
AUTO_MARGIN = 1.25

# Nor below this many discs, whatever the model says: the line through the calibration rows
# predicts the persistent kernel on two threads 1.25x the serial kernel from ~250 discs on the
# development machine (its gain grows with N, a line's hardly), but whole runs of the
# Quick-start program there (7 load steps, 2026-12-22,
# results/bench/e2e-2026-12-22-3bb11ce-q*.jsonl) were 1.05x as fast at 900 discs and 1.56x at
# 2000: with a few hundred pairs per member a step is mostly its barriers and the serial parts.
AUTO_MIN_N = 2000


def default_path() -> Path:
    """Where ``bench --calibrate`` writes and :func:`load` reads: $TAICHI_DEM_COST_FILE, else
    ~/.cache/taichi-dem/step_cost.json."""
    env = os.environ.get("TAICHI_DEM_COST_FILE")
    return Path(env) if env else Path.home() / ".cache" / "taichi-dem" / "step_cost.json"


def load(path: str | Path | None = None) -> CostModel:
    """The calibration file at ``path`` (default :func:`default_path`) if it exists, else
    :data:`DEFAULT`. A file that exists but is not a cost model is an error naming it."""
    path = Path(path) if path is not None else default_path()
    if not path.is_file():
        return DEFAULT
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc}); rewrite it with `taichi-dem bench "
                         "--calibrate`") from None
    return CostModel.from_json(data, str(path))


def fit(rows: list[dict], measured_on: str) -> CostModel:
    """Least-squares fit of the StepCost of every (kernel, threads) in ``rows`` (bench rows with
    n, pairs_listed, us_per_step, kernel, threads), minimising the relative error; a coefficient
    that would come out negative is dropped (set to 0) and the others refitted. Needs three rows
    per (kernel, threads) with at least two different pairs-per-disc ratios or N."""
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["kernel"], int(r["threads"])), []).append(r)
    costs = {}
    for key, rs in groups.items():
        if len(rs) < 3:
            raise ValueError(f"fit: {len(rs)} measurements of kernel {key[0]} on {key[1]} threads: "
                             "need at least 3 (several N, both scenes)")
        a = np.array([[1.0, r["n"], r["pairs_listed"]] for r in rs])
        t = np.array([r["us_per_step"] * 1e-6 for r in rs])
        w = a / t[:, None]  # relative residuals: (a x - t) / t
        keep = [0, 1, 2]
        while True:
            coef, *_ = np.linalg.lstsq(w[:, keep], np.ones(len(t)), rcond=None)
            if np.all(coef >= 0) or len(keep) == 1:
                break
            keep.pop(int(np.argmin(coef)))
        full = np.zeros(3)
        full[keep] = np.maximum(coef, 0.0)
        costs[key] = StepCost(*(float(c) for c in full))
    ns = [int(r["n"]) for r in rows]
    return CostModel(costs, measured_on, (min(ns), max(ns)))


def auto_kernel(model: CostModel, threads: int, n: int) -> str:
    """The step kernel ``auto`` runs on a CPU with ``threads`` threads for ``n`` discs under
    ``model``: "serial" unless "persistent" (measured on >= 2 threads) or "parallel" is predicted
    at least :data:`AUTO_MARGIN` times faster at the dense packing's listed pairs and no slower
    at the loose one's (:data:`PAIRS_PER_DISC`; of two kernels that both pass, the one with the
    larger gain at the dense packing). A run goes through both, but the loose bench scene (the
    first 500 steps of a run) is not where a run spends its time: the paper's case at N = 9000
    ran 1.27-2.00x as fast end to end on the persistent kernel on 2 threads (five pairs of
    runs, 2026-12-22), 1.34-1.93x in its first load step (the compaction from the loose start),
    where the bench scenes gave 1.0-1.2x loose and 1.6-1.7x dense at 4000 and 16,000 discs
    (README, "Engine benchmark"). "serial" below
    :data:`AUTO_MIN_N` and below the smallest N the model was fitted on (not extrapolated
    there), and where the serial kernel was never measured."""
    serial = model.step_cost("serial", threads)
    if serial is None or n < AUTO_MIN_N or (model.fitted_n is not None and n < model.fitted_n[0]):
        return "serial"

    def gain(c: StepCost, scene: str) -> float:  # predicted speed-up over serial
        pairs = PAIRS_PER_DISC[scene] * n
        return serial[0].seconds(n, pairs) / c.seconds(n, pairs)

    best, best_gain = "serial", AUTO_MARGIN
    for kernel in ("persistent", "parallel"):
        found = model.step_cost(kernel, threads)
        if found is None or (kernel == "persistent" and found[1] < 2):
            continue
        dense = gain(found[0], "dense")
        if dense >= best_gain and gain(found[0], "loose") >= 1.0:
            best, best_gain = kernel, dense
    return best


def step_kernel(backend_cfg, n: int, model: CostModel | None = None,
                live_arch: str | None = None) -> str:
    """The step kernel of a Simulation of n discs (config [backend]): "serial" (many steps per
    call, serial loops), "parallel" (one call per step, parallel loops) or "persistent" (many
    steps per call on a team of threads, engine/persistent.py); ``auto`` as in the module
    docstring, under ``model`` (default :func:`load`). ``live_arch``: the arch Taichi runs on
    (``backend.current()``), when it is not the config's (an engine test on a GPU builds its
    Simulations from default configs): ``auto`` picks for a GPU if either is one."""
    if backend_cfg.kernel != "auto":
        return backend_cfg.kernel
    if backend_cfg.arch != "cpu" or live_arch not in (None, "cpu"):
        return "parallel"
    return auto_kernel(model or load(), backend_cfg.threads, n)
