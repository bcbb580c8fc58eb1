"""Uniform-grid binning and the half neighbour (Verlet) list in a doubly periodic box.

Discs are binned into ncx x ncy cells of size >= r_list by a counting sort (serial count and
prefix sum, deterministic), then each disc i lists the discs j > i of the 3 x 3 neighbouring cells
within r_list (minimum image). Along an axis with fewer than 3 cells the grid uses a single cell
(the stencil would otherwise visit the same cell twice). The caller guarantees L >= 2 r_list on
both axes, so minimum-image pairs are unique.

All kernels take their fields explicitly. ``build_half_list`` returns the number of pairs found
and the largest per-disc count; when either exceeds its buffer (pair capacity, scratch slots per
disc) nothing past the bound is written and the caller must grow the buffer and call again (never
a silent truncation).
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


@ti.kernel
def bin_discs(position: ti.template(), box: ti.template(), n: ti.i32, ncx: ti.i32, ncy: ti.i32,
              cell_of: ti.template(), cell_start: ti.template(), cell_cursor: ti.template(),
              cell_items: ti.template(), serial: ti.template()):
    """Counting sort of discs into cells: the disc ids of cell c are
    cell_items[cell_start[c]:cell_start[c+1]], in increasing id order (stable, deterministic).
    ``serial`` (compile-time bool) runs the per-disc loops serially too (cheaper on the CPU for
    small systems: no thread-pool dispatch)."""
    L = box[None]
    ti.loop_config(serialize=serial)
    for i in range(n):
        p = position[i]
        cx = ti.min(ti.max(ti.cast(ti.floor(p[0] / L[0] * ncx), ti.i32), 0), ncx - 1)
        cy = ti.min(ti.max(ti.cast(ti.floor(p[1] / L[1] * ncy), ti.i32), 0), ncy - 1)
        cell_of[i] = cx * ncy + cy
    ncell = ncx * ncy
    ti.loop_config(serialize=serial)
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
def min_image_inside(d, box):
    """Minimum image of d = x_j - x_i (m) for two points inside [0, L] (so |d| <= L): one
    conditional shift per axis, no division (the hot loops use it)."""
    return d - ti.select(d > 0.5 * box, box, 0.0) + ti.select(d < -0.5 * box, box, 0.0)


@ti.func
def _wrap(c, nc):
    """Cell index c in [-1, nc] wrapped into [0, nc)."""
    return ti.select(c < 0, c + nc, ti.select(c >= nc, c - nc, c))


@ti.kernel
def build_half_list(position: ti.template(), box: ti.template(), n: ti.i32, ncx: ti.i32,
                    ncy: ti.i32, r_list: ti.f64, cell_of: ti.template(), cell_start: ti.template(),
                    cell_items: ti.template(), slot_j: ti.template(), slots: ti.i32,
                    pair_start: ti.template(), pair_i: ti.template(), pair_j: ti.template(),
                    capacity: ti.i32, serial: ti.template()) -> ti.types.vector(2, ti.i32):
    """Half list grouped by i: pairs of disc i are pair_j[pair_start[i]:pair_start[i+1]], j > i.

    One pass over the 3 x 3 stencil writes the partners of disc i into its ``slots`` scratch
    slots ``slot_j[i*slots:(i+1)*slots]``, then a prefix sum and a compaction give the CSR list.
    Returns (number of pairs, largest per-disc count): a count > ``slots`` or a total >
    ``capacity`` means overflow, nothing past either bound was written, and the caller must grow
    that buffer and call again.
    """
    L = box[None]
    r2 = r_list * r_list
    sx = 1 if ncx >= 3 else 0
    sy = 1 if ncy >= 3 else 0
    ti.loop_config(serialize=serial)
    for i in range(n):
        xi = position[i]
        c = cell_of[i]
        cx = c // ncy
        cy = c % ncy
        count = 0
        for dx in range(-sx, sx + 1):
            nx = _wrap(cx + dx, ncx)
            for dy in range(-sy, sy + 1):
                nc = nx * ncy + _wrap(cy + dy, ncy)
                for s in range(cell_start[nc], cell_start[nc + 1]):
                    j = cell_items[s]
                    d = min_image_inside(position[j] - xi, L)
                    # branch-free: write the candidate, keep it by advancing the count
                    if count < slots:
                        slot_j[i * slots + count] = j
                    count += ti.select(j > i and d.dot(d) < r2, 1, 0)
        pair_start[i + 1] = count
    pair_start[0] = 0
    most = 0
    ti.loop_config(serialize=True)
    for i in range(n):
        most = ti.max(most, pair_start[i + 1])
        pair_start[i + 1] += pair_start[i]
    total = pair_start[n]
    if total <= capacity and most <= slots:
        ti.loop_config(serialize=serial)
        for i in range(n):
            base = pair_start[i]
            for c in range(pair_start[i + 1] - base):
                pair_i[base + c] = i
                pair_j[base + c] = slot_j[i * slots + c]
    return ti.Vector([total, most])
