"""The neighbour list: cell grid, half Verlet list, pair buffer and skin test in a periodic box.

Like jax-md's ``partition.py``, the list is an object of its own (:class:`NeighborList`), built
for N discs and rebuilt from the positions whenever the discs may have used up the skin.

* **Cell grid.** Discs are binned into ncx x ncy cells of size >= r_list by a counting sort
  (:meth:`NeighborList._counting_sort`), deterministic: counted, summed and scattered in one
  thread, or, in ``blocks`` (a GPU's choice, where one thread is slow: ``backend.sums``),
  counted with integer atomics, summed by blocks (:meth:`NeighborList._prefix_sum`) and each
  cell's discs sorted after the atomic scatter; both give each cell's discs in increasing
  order, the same cells. Along an axis with fewer than 3 cells the grid uses a single cell (the 3 x 3 stencil would otherwise visit the same cell twice). The grid cap
  per axis comes from N alone, so the grid, and with it the pair order and every floating-point
  sum, depends only on the current box (bitwise resume). The caller guarantees L >= 2 r_list on
  both axes, so minimum-image pairs are unique.
* **Half list.** Each disc i lists the discs j > i of the 3 x 3 neighbouring cells within r_list
  (minimum image), as a CSR grouped by i: ``pair_start``; the pairs themselves live in the
  :class:`PairBuffer`, padded to whole blocks of ``block`` pairs with a dummy pair (0, 1). The
  j-list (``jstart``, ``pb.jlist``) groups the same pairs by their second disc, so a disc can
  gather its forces in a fixed order without atomics (the same counting sort, of the pairs by
  their second disc).
* **History transfer.** Before a rebuild the current list becomes the previous one (``old_start``,
  ``pb.old_j``, ``pb.old_xi``) and ``old_of_new`` maps each disc slot to its slot in that list
  (the discs are renumbered when sorted by cell); a new pair takes the tangential stretch of the
  same two discs in the previous list, if any.
* **Skin test.** The positions and box at the build are kept (``x_ref``, ``box_ref``); a rebuild
  is due when a disc may move more than half of what is left of the skin (``disp_thr2``).
* **Overflow.** A build that finds more pairs than the pair buffer holds, or a disc with more
  partners than its scratch slots, writes nothing past either bound and reports the counts; the
  NeighborList grows that buffer and builds again: never a silent truncation. ``grows`` counts
  the pair buffers replaced by larger ones, ``rebuilds`` the builds since
  :meth:`NeighborList.reset_rebuilds`. Buffer sizes come from a short ladder (64, 96, 128, 192,
  256, ...: :func:`bucket`): Taichi compiles a kernel for each field shape it meets, so a run
  whose buffer grows in small steps would compile its step kernels again at every size.

The kernels are methods of the objects that own the fields; fields of the caller (positions, box,
box strain rate) and buffers that are replaced when they grow are passed in explicitly.
"""


import math

import numpy as np
import taichi as ti

from taichi_dem.engine import backend

REBUILT = 0  # codes of NeighborList.rebuild_fused
BAD_BOX = 1
OVERFLOW = 2
SCAN_BLOCK = 1024  # entries one task of the block prefix sums adds up in order


def grid_shape(box, r_list: float, max_cells: tuple[int, int]) -> tuple[int, int]:
    """Cells per axis for a box (Lx, Ly) (m): floor(L / r_list), 1 if that is < 3, capped."""
    shape = []
    for length, cap in zip(box, max_cells):
        n = min(int(math.floor(length / r_list)), cap)  # cap first: 2 cells would miss pairs
        shape.append(1 if n < 3 else n)
    return shape[0], shape[1]


@ti.func
def min_image_inside(d, box):
    """Minimum image of d = x_j - x_i (m) for two points inside [0, L] (so |d| <= L): one
    conditional shift per axis, no division (the hot loops use it; the numpy twin is
    ``taichi_dem.geometry.minimum_image``)."""
    return d - ti.select(d > 0.5 * box, box, 0.0) + ti.select(d < -0.5 * box, box, 0.0)


@ti.func
def _cell(p, L, ncx, ncy):
    """Cell index of the point p in the box L (m) on an ncx x ncy grid (column-major in y)."""
    cx = ti.min(ti.max(ti.cast(ti.floor(p[0] / L[0] * ncx), ti.i32), 0), ncx - 1)
    cy = ti.min(ti.max(ti.cast(ti.floor(p[1] / L[1] * ncy), ti.i32), 0), ncy - 1)
    return cx * ncy + cy


@ti.func
def _meet(team: ti.template(), r, phase: ti.template()):
    """The team's barrier round r after phase ``phase`` of NeighborList.rebuild_team; returns 1
    if the team was aborted. A team whose ``abort_in_rebuild`` is that phase aborts there (the
    tests' fault injection, compile time)."""
    if ti.static(team.abort_in_rebuild == phase):
        team.abort()
    return team.sync(r)


@ti.func
def _wrap(c, nc):
    """Cell index c in [-1, nc] wrapped into [0, nc)."""
    return ti.select(c < 0, c + nc, ti.select(c >= nc, c - nc, c))


@ti.func
def _sort_range(a: ti.template(), lo, hi):
    """Insertion sort of a[lo:hi] in increasing order (a cell's discs, a disc's j-list pairs:
    a few entries each)."""
    for s in range(lo + 1, hi):
        v = a[s]
        t = s
        while t > lo and a[t - 1] > v:
            a[t] = a[t - 1]
            t -= 1
        a[t] = v


def bucket(capacity: int) -> int:
    """The smallest size >= ``capacity`` (and >= 64) of the form 2^k or 3 * 2^k: at most 1.5x
    the request, few distinct sizes (module docstring)."""
    size = 64
    while size < capacity:
        size = size * 3 // 2 if size & (size - 1) == 0 else size * 4 // 3
    return size


@ti.data_oriented
class PairBuffer:
    """Fixed-capacity per-pair storage (``capacity`` rounded up by :func:`bucket`); the
    NeighborList replaces it by a larger one when a build finds more pairs than it holds. Forces
    and stretches are written by the pair loop."""

    def __init__(self, capacity: int, fp):
        backend.keep_alive(self)
        self.capacity = c = bucket(int(capacity))
        self.pair_i = ti.field(ti.i32, c)  # first disc (internal index)
        self.pair_j = ti.field(ti.i32, c)  # second disc, j > i
        self.xi = ti.field(fp, c)  # tangential spring stretch along t, m
        self.xi_saved = ti.field(fp, c)  # xi at the start of a chunk (persistent kernel), m
        self.force = ti.Vector.field(2, fp, c)  # force on i, N
        self.torque = ti.field(fp, c)  # R f_t: torque on both discs, N m
        self.jlist = ti.field(ti.i32, c)  # pair ids grouped by their second disc
        self.old_j = ti.field(ti.i32, c)  # the previous list (for history transfer)
        self.old_xi = ti.field(fp, c)  # m


@ti.data_oriented
class NeighborList:
    """Half Verlet list of ``n`` discs with list radius ``r_list`` (m) and ``skin`` (m), for a
    step ``dt`` (s) (the skin test predicts one step ahead); ``fp`` the float type, ``serial``
    (compile-time) runs the per-disc loops serially, ``pair_capacity`` the initial pairs per
    disc of the pair buffer, ``block`` the pair-loop block the list is padded to; ``blocks``
    (compile-time, parallel lists only) the counting sorts and prefix sums in parallel, in
    blocks of ``scan_block`` entries for the sums. See the module docstring."""

    def __init__(self, n: int, r_list: float, skin: float, dt: float, fp, serial: bool,
                 pair_capacity: int, block: int, blocks: bool = False,
                 scan_block: int = SCAN_BLOCK):
        backend.keep_alive(self)
        self.n = n
        self.r_list = float(r_list)
        self.skin = float(skin)
        self.dt = float(dt)
        self.fp = fp
        self.serial = serial
        self.blocks = bool(blocks) and not serial
        self.block = int(block)
        cap = max(8, math.isqrt(4 * n))  # from N alone (see module docstring)
        self.max_cells = (cap, cap)
        ncell = cap * cap
        self.cell_of = ti.field(ti.i32, n)
        self.cell_start = ti.field(ti.i32, ncell + 1)
        self.cell_cursor = ti.field(ti.i32, ncell + 1)
        self.cell_items = ti.field(ti.i32, n)
        self.scan_block = int(scan_block)
        # the block prefix sums' running offset per block, over the longest array summed
        self.scan_offset = (ti.field(ti.i32, max(ncell, n) // self.scan_block + 2)
                            if self.blocks else None)
        self.slots = 12  # scratch slots per disc for the list build (grows on overflow)
        self.slot_j = ti.field(ti.i32, n * self.slots)
        self.pair_start = ti.field(ti.i32, n + 1)
        self.jstart = ti.field(ti.i32, n + 1)
        self.jcursor = ti.field(ti.i32, n)
        self.old_start = ti.field(ti.i32, n + 1)
        self.old_of_new = ti.field(ti.i32, n)
        self.x_ref = ti.Vector.field(2, fp, n)  # position at the last build, m
        self.box_ref = ti.Vector.field(2, fp, ())  # box at the last build, m
        self.disp_thr2 = ti.field(ti.f64, ())  # squared displacement allowed before rebuild, m^2
        self.npairs = ti.field(ti.i32, ())
        self.team_code = ti.field(ti.i32, ())  # the code of a team rebuild, for all members
        self.building = ti.field(ti.i32, ())  # 1 while a team rebuild is under way
        self.pb = PairBuffer(max(64, pair_capacity * n), fp)
        self.rebuilds = 0
        self.grows = 0

    @property
    def _np_fp(self):
        return np.float64 if self.fp == ti.f64 else np.float32

    def reset_rebuilds(self):
        """Count rebuilds from zero (a fresh state: the disc-sort schedule restarts)."""
        self.rebuilds = 0

    def arrays(self) -> dict[str, np.ndarray]:
        """The list as it stands, for comparing lists entry for entry: each disc's cell
        ``cell_of`` (n,), the disc slots in cell order ``cell_items`` (n,), the CSR starts
        ``pair_start`` (n+1,), the pairs' discs ``pair_i``, ``pair_j`` (npairs,), the j-list
        starts ``jstart`` (n+1,) and pair ids ``jlist`` (npairs,)."""
        m = self.npairs[None]
        return {"cell_of": self.cell_of.to_numpy(), "cell_items": self.cell_items.to_numpy(),
                "pair_start": self.pair_start.to_numpy(), "pair_i": self.pb.pair_i.to_numpy()[:m],
                "pair_j": self.pb.pair_j.to_numpy()[:m], "jstart": self.jstart.to_numpy(),
                "jlist": self.pb.jlist.to_numpy()[:m]}

    # ------------------------------------------------------------------ building
    def keep_previous(self):
        """The current list becomes the previous one (history transfer source), disc slots
        unchanged until :meth:`renumbered` says otherwise."""
        self._copy_to_old(self.pb)
        self._identity_map()

    def cell_order(self, position, box, box_np) -> ti.Field:
        """Bin the discs; returns the field of disc slots sorted by cell (a permutation)."""
        ncx, ncy = grid_shape(box_np, self.r_list, self.max_cells)
        self.bin(position, box, self.n, ncx, ncy)
        return self.cell_items

    @ti.kernel
    def renumbered(self, order: ti.template()):
        """The discs were permuted: new slot k is old slot order[k]."""
        ti.loop_config(serialize=self.serial)
        for k in range(self.n):
            self.old_of_new[k] = order[k]

    def load_history(self, i: np.ndarray, j: np.ndarray, xi: np.ndarray):
        """Write a tangential history as the previous list: pairs i < j (disc slots, sorted by
        (i, j)) with stretch xi (m) along their tangent; disc slots unchanged."""
        if len(i) > self.pb.capacity:
            self.pb = PairBuffer(int(1.5 * len(i)), self.fp)
            self.grows += 1
        start = np.zeros(self.n + 1, np.int64)
        np.add.at(start, i + 1, 1)
        m = len(j)
        oj = np.zeros(max(m, 1), np.int32)
        ox = np.zeros(max(m, 1), self._np_fp)
        oj[:m] = j
        ox[:m] = xi
        # one kernel, not a from_numpy per field (compiled again for every list: Simulation)
        self._load_old(self.pb, np.cumsum(start).astype(np.int32), oj, ox, m)

    @ti.kernel
    def _load_old(self, pb: ti.template(), start: ti.types.ndarray(), oj: ti.types.ndarray(),
                  ox: ti.types.ndarray(), m: ti.i32):
        for k in range(self.n + 1):
            self.old_start[k] = start[k]
        for k in range(self.n):
            self.old_of_new[k] = k
        for k in range(m):
            pb.old_j[k] = oj[k]
            pb.old_xi[k] = ox[k]

    def build(self, position, box, rate, box_np):
        """Build the list for ``position`` (field (n,) of 2-vectors, m) in ``box`` (0-d field,
        m; ``box_np`` its numpy value) with box strain rate ``rate`` (0-d field, 1/s): binning,
        half list (growing the buffers until it fits), history transfer, j-list, reference."""
        ncx, ncy = grid_shape(box_np, self.r_list, self.max_cells)
        self.bin(position, box, self.n, ncx, ncy)
        while True:
            total, most = self.half_list(position, box, self.n, ncx, ncy, self.slot_j, self.slots,
                                         self.pb, self.pb.capacity - self.block)
            if most > self.slots:  # scratch slots per disc full: grow them (never truncate)
                self.slots = int(most * 1.5) + 1
                self.slot_j = ti.field(ti.i32, self.n * self.slots)
                continue
            if total <= self.pb.capacity - self.block:  # room for the block padding
                break
            bigger = PairBuffer(int(total * 1.5) + 64, self.fp)
            self._copy_old_between(self.pb, bigger)
            self.pb = bigger
            self.grows += 1
        self.npairs[None] = total
        self._transfer_history(self.pb)
        self._build_jlist(self.pb)
        self._reset_reference(position, box, rate)
        self.rebuilds += 1

    def rebuild(self, position, box, rate) -> int:
        """:meth:`keep_previous` and :meth:`build` in one kernel launch (serial lists only;
        the Python round trips of the multi-kernel build cost ~2.8 ms per rebuild at N = 900,
        measured, against ~40 steps between rebuilds of a loose sample). Returns REBUILT, or
        BAD_BOX (nothing done: the caller reports the box). An overflowing buffer is grown by
        the multi-kernel :meth:`build`, after the fused kernel has kept the previous list."""
        code = self.rebuild_kernel(position, box, rate, self.slot_j, self.slots, self.pb,
                                   self.pb.capacity - self.block)
        if code == BAD_BOX:
            return code
        if code == OVERFLOW:
            self.finish_overflowed(position, box, rate)
        else:
            self.rebuilds += 1
        return REBUILT

    def finish_overflowed(self, position, box, rate):
        """Complete a rebuild that the fused function left at OVERFLOW (the previous list is
        already kept): the multi-kernel build, which grows the buffers."""
        self.build(position, box, rate, box.to_numpy().astype(np.float64))

    # ------------------------------------------------------------------ kernels
    @ti.kernel
    def rebuild_kernel(self, position: ti.template(), box: ti.template(), rate: ti.template(),
                       slot_j: ti.template(), slots: ti.i32, pb: ti.template(),
                       capacity: ti.i32) -> ti.i32:
        return self.rebuild_fused(position, box, rate, slot_j, slots, pb, capacity)

    @ti.func
    def rebuild_fused(self, position: ti.template(), box: ti.template(), rate: ti.template(),
                      slot_j: ti.template(), slots, pb: ti.template(), capacity):
        """The whole rebuild of a serial list inside a kernel (same loops, same order as
        keep_previous + build, so the same bits): grid shape and box check, previous list kept,
        binning, half list, history transfer, j-list, reference. Returns REBUILT; BAD_BOX (a box
        length not finite or below 2 r_list: nothing changed); OVERFLOW (the previous list is
        kept, the new one does not fit: :meth:`finish_overflowed` grows the buffers)."""
        L = box[None]
        g = self._grid(L)
        ncx, ncy = g[0], g[1]
        code = BAD_BOX
        if g[2] == 1:
            self._copy_to_old_f(pb)
            self._identity_map_f()
            self._bin(position, L, self.n, ncx, ncy)
            got = self._half_list(position, L, self.n, ncx, ncy, slot_j, slots, pb, capacity)
            code = OVERFLOW
            if got[0] <= capacity and got[1] <= slots:
                self.npairs[None] = got[0]
                self._transfer_history_f(pb)
                self._build_jlist_f(pb)
                self._reset_reference_f(position, box, rate)
                code = REBUILT
        return code

    @ti.func
    def _grid(self, L):
        """(ncx, ncy, ok) for the box L (m): :func:`grid_shape` in a kernel; ok = 0 when a box
        length is not finite or below 2 r_list (BAD_BOX)."""
        r_list = ti.cast(self.r_list, ti.f64)
        lx = ti.cast(L[0], ti.f64)
        ly = ti.cast(L[1], ti.f64)
        ok = 0
        ncx = 1
        ncy = 1
        if (lx >= 2.0 * r_list and ly >= 2.0 * r_list and not ti.math.isinf(lx)
                and not ti.math.isinf(ly)):
            ok = 1
            # grid_shape(): floor(L / r_list) capped per axis, 1 if that is < 3
            ncx = ti.min(ti.cast(ti.floor(lx / r_list), ti.i32), self.max_cells[0])
            ncy = ti.min(ti.cast(ti.floor(ly / r_list), ti.i32), self.max_cells[1])
            ncx = ti.select(ncx < 3, 1, ncx)
            ncy = ti.select(ncy < 3, 1, ncy)
        return ti.Vector([ncx, ncy, ok])

    @ti.func
    def rebuild_team(self, team: ti.template(), t, r0, position: ti.template(),
                     box: ti.template(), rate: ti.template(), slot_j: ti.template(), slots,
                     pb: ti.template(), capacity):
        """:meth:`rebuild_fused` run by member t of a persistent team (``engine/persistent.py``)
        whose members all call it between the same two steps, starting at barrier round r0:
        the same loops, each split over the members where its items are independent (the
        copy of the previous list, the cells of the discs, each disc's partners, the compaction,
        the history transfer), the order-dependent ones (the counting sort into cells, the
        prefix sum, the j-list, the reference) on one member, so the same bits. Phases:

        1. all: previous list kept, discs' cells, cells cleared  | barrier
        2. member 0: counting sort into cells                    | barrier
        3. all: partners of their discs into the scratch slots   | barrier
        4. member 0: prefix sum, overflow test                   | barrier
        5. all: compaction of their discs                        | barrier
        6. member 0: j-list; the others (all if alone): history transfer, padding | barrier
        7. member 0: reference positions, box, threshold

        Returns (code, barrier rounds used, aborted). ``building`` is 1 from phase 1 until the
        caller clears it after phase 7: a team aborted in between leaves the previous list in
        ``old_start`` / ``old_j``, and :meth:`restore_previous` puts it back.
        """
        L = box[None]
        g = self._grid(L)
        ncx, ncy = g[0], g[1]
        code = BAD_BOX
        r = r0
        aborted = 0
        if g[2] == 1:  # every member reads the same box: all take this branch or none
            if t == 0:
                self.building[None] = 1
            d = team.share(t, self.n)
            o = team.share(t, self.npairs[None])
            for k in range(o[0], o[1]):
                pb.old_j[k] = pb.pair_j[k]
                pb.old_xi[k] = pb.xi[k]
            for i in range(d[0], d[1]):
                self.old_start[i] = self.pair_start[i]
                self.old_of_new[i] = i
                self.cell_of[i] = _cell(position[i], L, ncx, ncy)
            if t == team.size - 1:
                self.old_start[self.n] = self.pair_start[self.n]
            c = team.share(t, ncx * ncy + 1)
            for k in range(c[0], c[1]):
                self.cell_start[k] = 0
                self.cell_cursor[k] = 0
            aborted = _meet(team, r, 1)
            r += 1
            if aborted == 0:
                if t == 0:
                    self._sort_into_cells(self.n, ncx * ncy)
                aborted = _meet(team, r, 2)
                r += 1
            if aborted == 0:
                for i in range(d[0], d[1]):
                    self.pair_start[i + 1] = self._partners(position, L, i, ncx, ncy, slot_j,
                                                            slots)
                aborted = _meet(team, r, 3)
                r += 1
            if aborted == 0:
                if t == 0:
                    got = self._count_to_start(self.n)
                    self.team_code[None] = OVERFLOW
                    if got[0] <= capacity and got[1] <= slots:
                        self.npairs[None] = got[0]
                        self.team_code[None] = REBUILT
                aborted = _meet(team, r, 4)
                r += 1
                code = self.team_code[None]
            if aborted == 0 and code == REBUILT:
                for i in range(d[0], d[1]):
                    self._compact(pb, i, slot_j, slots)
                aborted = _meet(team, r, 5)
                r += 1
            if aborted == 0 and code == REBUILT:
                if t == 0:
                    self._build_jlist_f(pb)
                helpers = ti.static(max(team.size - 1, 1))  # members doing the transfer
                m = t - ti.static(min(team.size - 1, 1))  # t's place among them (or -1)
                if m >= 0:
                    for k in range(m * self.npairs[None] // helpers,
                                   (m + 1) * self.npairs[None] // helpers):
                        self._transfer_one(pb, k)
                    if m == helpers - 1:
                        self._pad(pb)
                aborted = _meet(team, r, 6)
                r += 1
            if aborted == 0 and code == REBUILT and t == 0:
                self._reset_reference_f(position, box, rate)
        return ti.Vector([code, r - r0, aborted])

    @ti.kernel
    def restore_previous(self, pb: ti.template()):
        """After a team aborted inside :meth:`rebuild_team`: the previous list whole again from
        its copy (``old_start``, ``pb.old_j``; the caller restores the stretches), with its
        padding and j-list, exactly as it was built."""
        ti.loop_config(serialize=True)
        for i in range(self.n + 1):
            self.pair_start[i] = self.old_start[i]
        self.npairs[None] = self.old_start[self.n]
        ti.loop_config(serialize=True)
        for i in range(self.n):
            for k in range(self.old_start[i], self.old_start[i + 1]):
                pb.pair_i[k] = i
                pb.pair_j[k] = pb.old_j[k]
        self._pad(pb)
        self._build_jlist_f(pb)
        self.building[None] = 0

    @ti.func
    def undo_overflowed(self):
        """After :meth:`rebuild_fused` returned OVERFLOW: the previous list's CSR back (the
        overflowed build rewrote only ``pair_start`` and the cell bins, not the pairs, their
        history or the j-list), so the buffer holds the previous list whole again."""
        ti.loop_config(serialize=True)
        for i in range(self.n + 1):
            self.pair_start[i] = self.old_start[i]

    # ``bin`` and ``half_list`` work on the first n <= self.n discs (the list's own builds use
    # all of them): the grid tests run discs of many counts through one compiled list.
    @ti.kernel
    def bin(self, position: ti.template(), box: ti.template(), n: ti.i32, ncx: ti.i32,
            ncy: ti.i32):
        """Counting sort of discs 0..n-1 into ncx x ncy cells: the disc slots of cell c are
        cell_items[cell_start[c]:cell_start[c+1]], in increasing order (stable, deterministic)."""
        self._bin(position, box[None], n, ncx, ncy)

    @ti.func
    def _bin(self, position: ti.template(), L, n, ncx, ncy):
        ti.loop_config(serialize=self.serial)
        for i in range(n):
            self.cell_of[i] = _cell(position[i], L, ncx, ncy)
        ti.loop_config(serialize=self.serial)
        for c in range(ncx * ncy + 1):
            self.cell_start[c] = 0
            self.cell_cursor[c] = 0
        self._sort_into_cells(n, ncx * ncy)

    @ti.func
    def _sort_into_cells(self, n, ncell):
        """The counting sort of :meth:`bin` once ``cell_of`` is set and the cells cleared."""
        self._counting_sort(self.cell_of, n, ncell, self.cell_start, self.cell_cursor,
                            self.cell_items)

    @ti.func
    def _counting_sort(self, key: ti.template(), m, bins, start: ti.template(),
                       cursor: ti.template(), out: ti.template()):
        """Items 0 .. m-1 grouped by their bin key[k] in 0 .. bins-1: bin b's items, in
        increasing order, are out[start[b]:start[b+1]] (start[0 .. bins] and cursor[0 .. bins-1]
        zero on entry). In one thread (a stable scatter), or in ``blocks``: atomic counts, the
        block prefix sum, an atomic scatter, then each bin sorted (the same result)."""
        if ti.static(not self.blocks):
            ti.loop_config(serialize=True)
            for k in range(m):
                start[key[k] + 1] += 1
            self._prefix_sum(start, bins)
            ti.loop_config(serialize=True)
            for k in range(m):
                b = key[k]
                out[start[b] + cursor[b]] = k
                cursor[b] += 1
        else:
            for k in range(m):
                ti.atomic_add(start[key[k] + 1], 1)
            self._prefix_sum(start, bins)
            for k in range(m):
                b = key[k]
                out[start[b] + ti.atomic_add(cursor[b], 1)] = k
            for b in range(bins):
                _sort_range(out, start[b], start[b + 1])

    @ti.func
    def _prefix_sum(self, a: ti.template(), m):
        """In place a[k] = a[0] + ... + a[k] for k = 0 .. m: in one thread, or in ``blocks`` of
        ``scan_block`` entries summed in parallel, their offsets in one thread, then added in
        parallel (integers: the same sums in any order; top-level loops: call it at a kernel's
        top level)."""
        if ti.static(not self.blocks):
            ti.loop_config(serialize=True)
            for k in range(m):
                a[k + 1] += a[k]
        else:
            B = ti.static(self.scan_block)
            blocks = m // B + 1  # entries 0 .. m
            for b in range(blocks):
                for k in range(b * B + 1, ti.min(b * B + B, m + 1)):
                    a[k] += a[k - 1]
            self.scan_offset[0] = 0
            ti.loop_config(serialize=True)
            for b in range(blocks):
                self.scan_offset[b + 1] = self.scan_offset[b] + a[ti.min(b * B + B, m + 1) - 1]
            for k in range(B, m + 1):
                a[k] += self.scan_offset[k // B]

    @ti.kernel
    def half_list(self, position: ti.template(), box: ti.template(), n: ti.i32, ncx: ti.i32,
                  ncy: ti.i32, slot_j: ti.template(), slots: ti.i32, pb: ti.template(),
                  capacity: ti.i32) -> ti.types.vector(2, ti.i32):
        """Half list of the binned discs 0..n-1: pairs of disc i are pb.pair_j[pair_start[i]:
        pair_start[i+1]], j > i, within r_list.

        One pass over the 3 x 3 stencil writes the partners of disc i into its ``slots`` scratch
        slots ``slot_j[i*slots:(i+1)*slots]``, then a prefix sum and a compaction give the CSR
        list. Returns (number of pairs, largest per-disc count): a count > ``slots`` or a total
        > ``capacity`` means overflow; nothing past either bound was written.
        """
        return self._half_list(position, box[None], n, ncx, ncy, slot_j, slots, pb, capacity)

    @ti.func
    def _half_list(self, position: ti.template(), L, n, ncx, ncy, slot_j: ti.template(), slots,
                   pb: ti.template(), capacity):
        ti.loop_config(serialize=self.serial)
        for i in range(n):
            self.pair_start[i + 1] = self._partners(position, L, i, ncx, ncy, slot_j, slots)
        got = self._count_to_start(n)
        fits = got[0] <= capacity and got[1] <= slots
        ti.loop_config(serialize=self.serial)
        for i in range(n):  # top level, parallel on a parallel list (not inside an "if")
            if fits:
                self._compact(pb, i, slot_j, slots)
        return got

    @ti.func
    def _partners(self, position: ti.template(), L, i, ncx, ncy, slot_j: ti.template(), slots):
        """The partners j > i of disc i within r_list in the 3 x 3 stencil of its cell, into
        its scratch slots (at most ``slots`` written); returns how many there are.

        The stencil's three cells of one grid column (cy - 1, cy, cy + 1) are consecutive cell
        indices, so unless they wrap around the box their discs are one range of
        ``cell_items``: one loop instead of three, the same candidates in the same order (the
        same list, bit for bit). In a loose sample (half a disc a cell) the loop set-ups and
        their mispredicted exits were most of the build: half_list 1.0 ms at N = 9000."""
        r_list = ti.cast(self.r_list, ti.f64)  # an f64 value, also in f32 runs
        r2 = r_list * r_list
        sx = 1 if ncx >= 3 else 0
        sy = 1 if ncy >= 3 else 0
        xi = position[i]
        c = self.cell_of[i]
        cx = c // ncy
        cy = c % ncy
        count = 0
        for dx in range(-sx, sx + 1):
            col = _wrap(cx + dx, ncx) * ncy
            if sy == 1 and cy >= 1 and cy <= ncy - 2:  # cells cy - 1 .. cy + 1: one range
                count = self._candidates(position, L, xi, i, self.cell_start[col + cy - 1],
                                         self.cell_start[col + cy + 2], slot_j, slots, count, r2)
            else:
                for dy in range(-sy, sy + 1):
                    nc = col + _wrap(cy + dy, ncy)
                    count = self._candidates(position, L, xi, i, self.cell_start[nc],
                                             self.cell_start[nc + 1], slot_j, slots, count, r2)
        return count

    @ti.func
    def _candidates(self, position: ti.template(), L, xi, i, lo, hi, slot_j: ti.template(),
                    slots, count, r2):
        """The discs cell_items[lo:hi] that are partners of disc i (at xi, m) appended to its
        scratch slots after the ``count`` found so far; returns the new count."""
        for s in range(lo, hi):
            j = self.cell_items[s]
            d = min_image_inside(position[j] - xi, L)
            # branch-free: write the candidate, keep it by advancing the count
            if count < slots:
                slot_j[i * slots + count] = j
            count += ti.select(j > i and d.dot(d) < r2, 1, 0)
        return count

    @ti.func
    def _count_to_start(self, n):
        """Per-disc counts in pair_start[1:] -> the CSR starts (prefix sum: in one thread, or
        :meth:`_prefix_sum`'s in ``blocks``); returns (number of pairs, largest count)."""
        self.pair_start[0] = 0
        most = 0
        if ti.static(not self.blocks):
            ti.loop_config(serialize=True)
            for i in range(n):
                most = ti.max(most, self.pair_start[i + 1])
                self.pair_start[i + 1] += self.pair_start[i]
        else:
            for i in range(n):
                ti.atomic_max(most, self.pair_start[i + 1])
            self._prefix_sum(self.pair_start, n)
        return ti.Vector([self.pair_start[n], most])

    @ti.func
    def _compact(self, pb: ti.template(), i, slot_j: ti.template(), slots):
        """Disc i's partners from its scratch slots into the pair buffer."""
        base = self.pair_start[i]
        for c in range(self.pair_start[i + 1] - base):
            pb.pair_i[base + c] = i
            pb.pair_j[base + c] = slot_j[i * slots + c]

    @ti.kernel
    def _copy_to_old(self, pb: ti.template()):
        self._copy_to_old_f(pb)

    @ti.func
    def _copy_to_old_f(self, pb: ti.template()):
        ti.loop_config(serialize=self.serial)
        for i in range(self.n + 1):
            self.old_start[i] = self.pair_start[i]
        ti.loop_config(serialize=self.serial)
        for k in range(self.npairs[None]):
            pb.old_j[k] = pb.pair_j[k]
            pb.old_xi[k] = pb.xi[k]

    @ti.kernel
    def _copy_old_between(self, a: ti.template(), b: ti.template()):
        ti.loop_config(serialize=self.serial)
        for k in range(self.old_start[self.n]):
            b.old_j[k] = a.old_j[k]
            b.old_xi[k] = a.old_xi[k]

    @ti.kernel
    def _identity_map(self):
        self._identity_map_f()

    @ti.func
    def _identity_map_f(self):
        ti.loop_config(serialize=self.serial)
        for i in range(self.n):
            self.old_of_new[i] = i

    @ti.kernel
    def _transfer_history(self, pb: ti.template()):
        self._transfer_history_f(pb)

    @ti.func
    def _transfer_history_f(self, pb: ti.template()):
        """New pair (a, b) takes the stretch of the same discs in the previous list, if any."""
        ti.loop_config(serialize=self.serial)
        for k in range(self.npairs[None]):
            self._transfer_one(pb, k)
        self._pad(pb)

    @ti.func
    def _transfer_one(self, pb: ti.template(), k):
        """Pair k takes the stretch of the same discs in the previous list, if any."""
        oa = self.old_of_new[pb.pair_i[k]]
        ob = self.old_of_new[pb.pair_j[k]]
        lo = ti.min(oa, ob)
        hi = ti.max(oa, ob)
        # no sign change when the pair's order flips: the scalar stretch is the same seen
        # from either disc (n and t flip, and so does the vector stretch xi t of j relative
        # to i; the pair block's vt and f_t are invariant in the same way)
        xi = 0.0
        for s in range(self.old_start[lo], self.old_start[lo + 1]):
            if pb.old_j[s] == hi:
                xi = pb.old_xi[s]
        pb.xi[k] = xi

    @ti.func
    def _pad(self, pb: ti.template()):
        """Pad the list to whole blocks with a dummy pair (0, 1): computed, never read."""
        npairs = self.npairs[None]
        ti.loop_config(serialize=self.serial)
        for k in range(npairs, (npairs + self.block - 1) // self.block * self.block):
            pb.pair_i[k] = 0
            pb.pair_j[k] = 1
            pb.xi[k] = 0.0

    @ti.kernel
    def _build_jlist(self, pb: ti.template()):
        self._build_jlist_f(pb)

    @ti.func
    def _build_jlist_f(self, pb: ti.template()):
        """CSR of the pairs in which each disc is the second member, each disc's in increasing
        pair order: :meth:`_counting_sort` of the pairs by ``pair_j``."""
        ti.loop_config(serialize=self.serial)
        for i in range(self.n + 1):
            self.jstart[i] = 0
        ti.loop_config(serialize=self.serial)
        for i in range(self.n):
            self.jcursor[i] = 0
        self._counting_sort(pb.pair_j, self.npairs[None], self.n, self.jstart, self.jcursor,
                            pb.jlist)

    @ti.kernel
    def _reset_reference(self, position: ti.template(), box: ti.template(), rate: ti.template()):
        self._reset_reference_f(position, box, rate)

    @ti.func
    def _reset_reference_f(self, position: ti.template(), box: ti.template(), rate: ti.template()):
        ti.loop_config(serialize=self.serial)
        for i in range(self.n):
            self.x_ref[i] = position[i]
        self.box_ref[None] = box[None]
        self.update_threshold(box[None], rate[None])

    @ti.func
    def update_threshold(self, L, rate):
        """Displacement allowed before the skin is used up: 2 d + r_list * strain < skin, with
        the box strain since the build plus two steps at the current rate. L: box (m); rate:
        box strain rate (1/s). Negative (a rebuild is due) when nothing is left."""
        L0 = self.box_ref[None]
        strain = ti.max(ti.abs(ti.log(L[0] / L0[0])), ti.abs(ti.log(L[1] / L0[1])))
        strain += 2.0 * self.dt * ti.max(ti.abs(rate[0]), ti.abs(rate[1]))
        thr = 0.5 * (self.skin - self.r_list * strain)
        self.disp_thr2[None] = thr * thr if thr > 0 else -1.0
