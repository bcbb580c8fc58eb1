"""Analysis layer: granular cells and their statistics, pure numpy/scipy (no Taichi).

* ``cells`` — :func:`find_cells` (faces of the contact graph on the torus) -> ``CellResult``;
  single-polygon shape, cell polygons, eq. 2 (c = 2z/(z - 2)).
* ``stats`` — distributions P(c), P(v_c/v_g), P(b/a), means, the per-snapshot cell statistics.
* ``tailfit`` — the Clauset-Shalizi-Newman tail fit (the only fit: x_min, bootstrap, alternatives).
* ``shape`` — the vertex-ellipse shape estimator and <b/a> per order class.
* ``union_area`` — exact union area of the discs (e_union); ``balance`` — unbalanced force.
* ``ellipse_model`` — equal-sided c-gons inscribed in an ellipse (Fig. 9 lines).
* ``results`` — ``LoadStepCells``, the typed per-load-step result the figures and report read.
* ``run_cells`` — the cells of every load step of a run file, written to ``RUN.cells.h5``.
* ``packings`` — seeded lattices and random test packings with their contact pairs.
"""
