"""Tools layer: measurements, not part of a run.

* ``bench`` — ``taichi-dem bench``: engine speed (and the cells, render and LAMMPS benchmarks).
* ``scenes`` — the benchmark scenes (dense lattice, relaxed under the servo).
* ``bench_cells`` — ``find_cells`` against a networkx face traversal.
* ``bench_render`` — the frame renderer against matplotlib and PIL.
* ``bench_lammps`` — the same scene in LAMMPS.
* ``study`` — ``taichi-dem study``: speed against error of the numerical knobs.
* ``executor`` — Dask: local cluster, external scheduler, Slurm; tasks in child processes.
* ``sweep`` — the sweep file (grid, set, case, where, cluster), run names, validation.
* ``sweep_run`` — ``taichi-dem sweep``: running a sweep, restartable; manifest and CSV.
* ``bench_sweep`` — sweep throughput against the same runs one after another.
* ``bench_team`` — the pair loop on a persistent-thread team: one thread, split, with barriers
  (imports Taichi at import: its probe kernels are module-level).
* ``bench_table`` — Markdown tables of saved bench rows: where each kernel wins, the estimate check.
* ``ensemble`` — ``taichi-dem ensemble``: statistics over seeds, group differences.
* ``ensemble_report`` — its HTML report (Figs. 2, 4, 5, 12 with error bars).
* ``trends`` — ``ensemble --trends``: the paper's six trends, each with its interval and verdict.
* ``markdown`` — the one Markdown table form of ``ensemble``, ``trends`` and ``bench_table``.
* ``readme_results`` — the README's result blocks rewritten (or checked) from ``results/``.
"""
