"""``taichi-dem bench --what lammps``: the same dense scene in LAMMPS, timed side by side.

The peer code is LAMMPS (``lmp`` on the PATH: Debian's ``lammps`` package, or the pip wheel
``lammps[mpi]``, whose ``bin/`` holds ``lmp`` and MPICH's ``mpirun``; GRANULAR package):
``pair_style hybrid/overlay gran/hooke/history`` (linear spring-dashpot normal force,
tangential spring-dashpot with history and a Coulomb slider) plus ``table`` (the capped, switched
DLVO force of eq. 1 tabulated in centre distance), ``fix nve/sphere disc`` (velocity Verlet with
disc rotation, I = m R^2 / 2) and ``fix enforce2d``, SI units, the same time step, Verlet skin
(0.2 R, checked every step) and state (positions, velocities, spins of the relaxed bench
packing). LAMMPS keeps the box fixed; our engine runs its stress servo in the timed steps, so the
comparison slightly favours LAMMPS. Both sides are timed over the same number of steps after a
warm-up; LAMMPS's own "Loop time" is used (no start-up or file reading).

Like with like: the data file cannot carry the tangential spring history, so each row compares
LAMMPS's forces of the starting state with ours of the same state with the history cleared and
the box still (:func:`reference_forces`): the 2D pressure (kinetic + virial, N/m) and the total
pair force on every disc (``write_dump`` after ``run 0``), as the max and rms over the discs of
|F_LAMMPS - F_ours| / F0 (F0 the pull-off force, the scene's force unit), beside the rms |F| / F0.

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

from taichi_dem.tools.scenes import bench_config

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
run 0
write_dump all custom forces.dump id fx fy modify sort id format float %.17g
run {warmup}
run {steps}
"""
    with open(os.path.join(folder, "in.bench"), "w") as f:
        f.write(text)
    return "in.bench"


def _mpirun(lmp: str) -> list[str]:
    """The mpirun beside ``lmp`` (pip wheel) or on the PATH, with Open MPI's flags if it is
    Open MPI (MPICH's Hydra takes none)."""
    here = os.path.join(os.path.dirname(lmp), "mpirun")
    mpirun = here if os.access(here, os.X_OK) else shutil.which("mpirun")
    if mpirun is None:
        raise RuntimeError("mpirun not found (beside lmp or on the PATH): needed for ranks > 1")
    version = subprocess.run([mpirun, "--version"], capture_output=True, text=True).stdout
    flags = ["--allow-run-as-root", "--oversubscribe"] if "Open MPI" in version else []
    return [mpirun, *flags]


def run_lammps(folder, ranks: int = 1, lmp: str = "lmp", timeout: float = 1800) -> dict:
    """Run the input in ``folder`` on ``ranks`` MPI ranks; returns the last loop's timing, the
    pressure at the start and the per-disc forces at the start (N, 2) N (id order)."""
    cmd = [lmp, "-in", "in.bench", "-log", "log.lammps", "-screen", "none"]
    if ranks > 1:
        cmd = [*_mpirun(lmp), "-np", str(ranks)] + cmd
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
    dump = np.loadtxt(os.path.join(folder, "forces.dump"), skiprows=9, ndmin=2)
    return {"loop_s": float(t), "ranks": int(procs), "steps": int(steps), "n": int(atoms),
            "pressure_at_start": float(p0.group(1)) if p0 else math.nan,
            "forces_at_start": dump[np.argsort(dump[:, 0]), 1:3]}


def find_lmp() -> str:
    """The LAMMPS executable: ``lmp`` or ``lmp_serial`` on the PATH."""
    lmp = shutil.which("lmp") or shutil.which("lmp_serial")
    if lmp is None:
        raise RuntimeError("LAMMPS not found: install it (Debian: apt-get install lammps; or "
                           "pip install 'lammps[mpi]' in a venv and put its bin/ on the PATH) so "
                           "that `lmp` is on the PATH")
    return lmp


def reference_forces(state, cfg):
    """Our side of the comparison: the Simulation of ``state``'s discs (positions, velocities,
    spins, box) with no tangential history and the box still, after its force evaluation
    (pressure(), disc_forces())."""
    from taichi_dem.engine import backend
    from taichi_dem.engine.simulation import Simulation

    if backend.current() is None:
        backend.init_from_config(cfg)
    return Simulation(cfg, state.position, state.box, state.velocity, state.angular_velocity,
                      warn=lambda *a: None)


def bench_lammps(state, ranks=(1, 2), steps: int = 2000, warmup: int = 200,
                 keep: str | None = None) -> list[dict]:
    """LAMMPS on ``state`` (the relaxed bench scene), one row per rank count (module docstring)."""
    lmp = find_lmp()
    sim = reference_forces(state, bench_config(state.n, "cpu", 1, "auto"))
    pressure = sim.pressure()
    forces = sim.disc_forces()
    f0 = sim.model.pull_off
    folder = keep or tempfile.mkdtemp(prefix="taichi_dem_lammps_")
    os.makedirs(folder, exist_ok=True)
    write_inputs(folder, state, sim.model, steps, warmup)
    rows = []
    for p in ranks:
        load0 = os.getloadavg()[0]
        r = run_lammps(folder, p, lmp)
        diff = np.linalg.norm(r["forces_at_start"] - forces, axis=1) / f0
        rows.append({"what": "lammps", "n": r["n"], "ranks": r["ranks"], "steps": r["steps"],
                     "steps_per_s": r["steps"] / r["loop_s"],
                     "particle_steps_per_s": r["n"] * r["steps"] / r["loop_s"],
                     "us_per_step": r["loop_s"] / r["steps"] * 1e6,
                     "pressure_lammps": r["pressure_at_start"], "pressure_taichi_dem": pressure,
                     "force_diff_max": float(diff.max()),
                     "force_diff_rms": float(np.sqrt(np.mean(diff**2))),
                     "force_rms": float(np.sqrt(np.mean(np.sum(forces**2, 1)))) / f0,
                     "lmp": lmp, "folder": folder, "load_before": load0,
                     "load_after": os.getloadavg()[0]})
    return rows
