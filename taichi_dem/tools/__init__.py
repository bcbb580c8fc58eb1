"""Tools layer: measurements, not part of a run.

* ``bench`` — ``taichi-dem bench``: engine speed (and the cells, render and LAMMPS benchmarks).
* ``scenes`` — the benchmark scenes (dense lattice, relaxed under the servo).
* ``bench_cells`` — ``find_cells`` against a networkx face traversal.
* ``bench_render`` — the frame renderer against matplotlib and PIL.
* ``bench_lammps`` — the same scene in LAMMPS.
* ``study`` — ``taichi-dem study``: speed against error of the numerical knobs.
"""
