"""``taichi-dem bench --what lammps``: the same dense scene in LAMMPS, timed side by side.

The peer code is LAMMPS (``lmp`` on the PATH, e.g. Debian's ``lammps`` package, GRANULAR
package): ``pair_style hybrid/overlay gran/hooke/history`` (linear spring-dashpot normal force,
tangential spring-dashpot with history and a Coulomb slider) plus ``table`` (the capped, switched
DLVO force of eq. 1 tabulated in centre distance), ``fix nve/sphere disc`` (velocity Verlet with
disc rotation, I = m R^2 / 2) and ``fix enforce2d``, SI units, the same time step, Verlet skin
(0.2 R, checked every step) and state (positions, velocities, spins of the relaxed bench
packing). LAMMPS keeps the box fixed; our engine runs its stress servo in the timed steps, so the
comparison slightly favours LAMMPS. Both sides are timed over the same number of steps after a
warm-up; LAMMPS's own "Loop time" is used (no start-up or file reading). As a check that both
codes compute the same forces, each row carries the pressure of the starting state from both
(LAMMPS's 2D pressure, kinetic + virial, N/m, against :meth:`Simulation.pressure`).

Parameter mapping (LAMMPS Hookean model, m_eff = m / 2 for equal discs):
Kn = k_n, Kt = k_s, gamma_n = c_n / m_eff, gamma_t = c_s / m_eff, xmu = mu, dampflag = 1.
LAMMPS bounds the tangential force by mu |F_n| with F_n its damped normal contact force; our
engine uses mu max(F_n, 0). The table has one sample per h_cut / (n_tab) over [R, 2R + h_cut], the
resolution of our table.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import tempfile

import numpy as np

from taichi_dem.tools.scenes import relaxed_scene

_LOOP = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")


def write_inputs(folder, state, md, steps: int, warmup: int) -> str:
    """Write ``scene.data``, ``dlvo.table`` and ``in.bench`` into ``folder``; returns the input
    file name. ``state``: a :class:`~taichi_dem.state.State` (position, velocity,
    angular_velocity and box are used); ``md``: the :class:`~taichi_dem.engine.model.Model`."""
    from taichi_dem.engine.forces import dlvo_force_np

    x, v, w, box = (getattr(state, k).tolist() for k in ("position", "velocity",
                                                          "angular_velocity", "box"))
    n = len(x)
    R, r_hi = float(md.radius), float(2 * md.radius + md.h_cut)
    with open(os.path.join(folder, "scene.data"), "w") as f:
        f.write(f"taichi-dem bench scene, {n} discs\n\n{n} atoms\n1 atom types\n\n")
        f.write(f"0 {box[0]!r} xlo xhi\n0 {box[1]!r} ylo yhi\n{-R!r} {R!r} zlo zhi\n\n")
        f.write("Atoms # sphere\n\n")  # id type diameter density x y z
        for k in range(n):
            f.write(f"{k + 1} 1 {2 * R!r} 1.0 {x[k][0]!r} {x[k][1]!r} 0.0\n")
        f.write("\nVelocities\n\n")  # id vx vy vz wx wy wz
        for k in range(n):
            f.write(f"{k + 1} {v[k][0]!r} {v[k][1]!r} 0.0 0.0 0.0 {w[k]!r}\n")
    samples = int(round((r_hi - R) / md.h_cut * max(md.dlvo_table, 2048))) + 1
    r = np.linspace(R, r_hi, samples)  # numpy floats: .tolist() below for plain reprs
    force = dlvo_force_np(r - 2 * R, md.vdw, md.edl, md.kappa, md.a_c, md.h_on, md.h_cut,
                          md.min_separation_rule)
    energy = np.concatenate([[0.0], np.cumsum(0.5 * (force[1:] + force[:-1]) * np.diff(r))])
    energy = energy[-1] - energy  # U(r) = int_r^r_hi F dr' (J)
    with open(os.path.join(folder, "dlvo.table"), "w") as f:
        f.write("# capped, switched DLVO force of eq. 1 (N) vs centre distance (m)\n\nDLVO\n")
        f.write(f"N {samples} R {R!r} {r_hi!r}\n\n")
        for k, (rk, ek, fk) in enumerate(zip(r.tolist(), energy.tolist(), force.tolist())):
            f.write(f"{k + 1} {rk!r} {ek!r} {fk!r}\n")
    m_eff = md.mass / 2
    skin = md.r_list - md.r_cut
    text = f"""# taichi-dem bench scene in LAMMPS (see taichi_dem/bench_lammps.py)
units si
dimension 2
boundary p p p
atom_style sphere
comm_modify vel yes
read_data scene.data
set type 1 mass {md.mass!r}
pair_style hybrid/overlay gran/hooke/history {md.kn!r} {md.ks!r} {md.cn / m_eff!r} {md.cs / m_eff!r} {md.mu!r} 1 table linear {samples}
pair_coeff * * gran/hooke/history
pair_coeff 1 1 table dlvo.table DLVO {r_hi!r}
neighbor {skin!r} bin
neigh_modify delay 0 every 1 check yes
fix integrate all nve/sphere disc
fix flat all enforce2d
timestep {md.dt!r}
thermo_style custom step press
thermo_modify format float %.12g
thermo {max(steps, 1)}
run {warmup}
run {steps}
"""
    with open(os.path.join(folder, "in.bench"), "w") as f:
        f.write(text)
    return "in.bench"


def run_lammps(folder, ranks: int = 1, lmp: str = "lmp", timeout: float = 1800) -> dict:
    """Run the input in ``folder`` on ``ranks`` MPI ranks; returns the last loop's timing."""
    cmd = [lmp, "-in", "in.bench", "-log", "log.lammps", "-screen", "none"]
    if ranks > 1:
        cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-np", str(ranks)] + cmd
    res = subprocess.run(cmd, cwd=folder, capture_output=True, text=True, timeout=timeout,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    log = open(os.path.join(folder, "log.lammps")).read() if os.path.exists(
        os.path.join(folder, "log.lammps")) else ""
    loops = _LOOP.findall(log)
    if res.returncode != 0 or not loops:
        raise RuntimeError(f"LAMMPS failed (rc {res.returncode}) in {folder}: "
                           f"{(res.stderr or log)[-2000:]}")
    t, procs, steps, atoms = loops[-1]
    p0 = re.search(r"Step\s+Press\s*\n\s*0\s+([0-9.eE+-]+)", log)
    return {"loop_s": float(t), "ranks": int(procs), "steps": int(steps), "n": int(atoms),
            "pressure_at_start": float(p0.group(1)) if p0 else math.nan}


def bench_lammps(n: int = 9000, ranks=(1, 2), steps: int = 2000, warmup: int = 200,
                 relax: int = 20000, keep: str | None = None) -> list[dict]:
    """LAMMPS on the bench scene (relaxed by our engine), one row per rank count."""
    lmp = shutil.which("lmp") or shutil.which("lmp_serial")
    if lmp is None:
        raise RuntimeError("LAMMPS not found: install it (Debian: apt-get install lammps) so "
                           "that `lmp` is on the PATH")
    sim = relaxed_scene(n, relax)
    state = sim.state(history=False)
    pressure = sim.pressure()  # N/m, the same state: a check that both codes see the same forces
    folder = keep or tempfile.mkdtemp(prefix="taichi_dem_lammps_")
    os.makedirs(folder, exist_ok=True)
    write_inputs(folder, state, sim.model, steps, warmup)
    rows = []
    for p in ranks:
        r = run_lammps(folder, p, lmp)
        rows.append({"what": "lammps", "n": r["n"], "ranks": r["ranks"], "steps": r["steps"],
                     "steps_per_s": r["steps"] / r["loop_s"],
                     "particle_steps_per_s": r["n"] * r["steps"] / r["loop_s"],
                     "us_per_step": r["loop_s"] / r["steps"] * 1e6,
                     "pressure_lammps": r["pressure_at_start"], "pressure_taichi_dem": pressure,
                     "folder": folder})
    return rows
