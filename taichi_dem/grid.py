"""Uniform-grid binning and the half neighbour (Verlet) list in a doubly periodic box.

Discs are binned into ncx x ncy cells of size >= r_list by a counting sort (serial count and
prefix sum, deterministic), then each disc i lists the discs j > i of the 3 x 3 neighbouring cells
within r_list (minimum image). Along an axis with fewer than 3 cells the grid uses a single cell
(the stencil would otherwise visit the same cell twice). The caller guarantees L >= 2 r_list on
both axes, so minimum-image pairs are unique.

All kernels take their fields explicitly. ``build_half_list`` returns the number of pairs found;
when it exceeds the pair capacity nothing past the capacity is written and the caller must grow
the buffer and call again (never a silent truncation).
"""


import math

import taichi as ti


def grid_shape(box, r_list: float, max_cells: tuple[int, int]) -> tuple[int, int]:
    """Cells per axis for a box (Lx, Ly) (m): floor(L / r_list), 1 if that is < 3, capped."""
    shape = []
    for length, cap in zip(box, max_cells):
        n = min(int(math.floor(length / r_list)), cap)  # cap first: 2 cells would miss pairs
        shape.append(1 if n < 3 else n)
    return shape[0], shape[1]


@ti.func
def min_image(d, box):
    """Minimum-image version of a separation vector d (m) in a box (Lx, Ly) (m)."""
    return d - box * ti.floor(d / box + 0.5)


@ti.kernel
def bin_discs(position: ti.template(), box: ti.template(), n: ti.i32, ncx: ti.i32, ncy: ti.i32,
              cell_of: ti.template(), cell_start: ti.template(), cell_cursor: ti.template(),
              cell_items: ti.template()):
    """Counting sort of discs into cells: the disc ids of cell c are
    cell_items[cell_start[c]:cell_start[c+1]], in increasing id order (stable, deterministic)."""
    L = box[None]
    for i in range(n):
        p = position[i]
        cx = ti.min(ti.max(ti.cast(ti.floor(p[0] / L[0] * ncx), ti.i32), 0), ncx - 1)
        cy = ti.min(ti.max(ti.cast(ti.floor(p[1] / L[1] * ncy), ti.i32), 0), ncy - 1)
        cell_of[i] = cx * ncy + cy
    ncell = ncx * ncy
    for c in range(ncell + 1):
        cell_start[c] = 0
        cell_cursor[c] = 0
    ti.loop_config(serialize=True)
    for i in range(n):
        cell_start[cell_of[i] + 1] += 1
    ti.loop_config(serialize=True)
    for c in range(ncell):
        cell_start[c + 1] += cell_start[c]
    ti.loop_config(serialize=True)
    for i in range(n):
        c = cell_of[i]
        cell_items[cell_start[c] + cell_cursor[c]] = i
        cell_cursor[c] += 1


@ti.func
def _visit_neighbours(i, position, box, ncx, ncy, r_list2, cell_of, cell_start, cell_items,
                      pair_j, base, capacity, write: ti.template()):
    """Count (and with write=True store from slot base) the j > i within r_list of disc i."""
    xi = position[i]
    c = cell_of[i]
    cx = c // ncy
    cy = c % ncy
    sx = 1 if ncx >= 3 else 0
    sy = 1 if ncy >= 3 else 0
    count = 0
    for dx in range(-sx, sx + 1):
        for dy in range(-sy, sy + 1):
            nc = ((cx + dx + ncx) % ncx) * ncy + (cy + dy + ncy) % ncy
            for s in range(cell_start[nc], cell_start[nc + 1]):
                j = cell_items[s]
                if j > i:
                    d = min_image(position[j] - xi, box)
                    if d.dot(d) < r_list2:
                        if ti.static(write):
                            if base + count < capacity:
                                pair_j[base + count] = j
                        count += 1
    return count


@ti.kernel
def build_half_list(position: ti.template(), box: ti.template(), n: ti.i32, ncx: ti.i32,
                    ncy: ti.i32, r_list: ti.f64, cell_of: ti.template(), cell_start: ti.template(),
                    cell_items: ti.template(), pair_start: ti.template(), pair_i: ti.template(),
                    pair_j: ti.template(), capacity: ti.i32) -> ti.i32:
    """Half list grouped by i: pairs of disc i are pair_j[pair_start[i]:pair_start[i+1]].

    Returns the number of pairs found (> capacity means overflow: the caller grows and retries).
    """
    L = box[None]
    r2 = r_list * r_list
    for i in range(n):
        pair_start[i + 1] = _visit_neighbours(i, position, L, ncx, ncy, r2, cell_of, cell_start,
                                              cell_items, pair_j, 0, capacity, False)
    pair_start[0] = 0
    ti.loop_config(serialize=True)
    for i in range(n):
        pair_start[i + 1] += pair_start[i]
    total = pair_start[n]
    if total <= capacity:
        for i in range(n):
            base = pair_start[i]
            _visit_neighbours(i, position, L, ncx, ncy, r2, cell_of, cell_start, cell_items,
                              pair_j, base, capacity, True)
            for k in range(base, pair_start[i + 1]):
                pair_i[k] = i
    return total
