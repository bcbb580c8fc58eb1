"""Grid binning and the half neighbour list equal brute-force minimum-image pairs."""

import numpy as np
import pytest
import taichi as ti
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from taichi_dem import config
from taichi_dem.engine import neighbor
from taichi_dem.engine import model
from taichi_dem.engine.simulation import Simulation, fresh_state
from taichi_dem.state import State

CFG = config.Config().replace(physics={"dlvo": False}, numerics={"chunk": 100})
MODEL = model.build_model(CFG)
R = MODEL.radius
RL = MODEL.r_list


def brute_pairs(x, box, r):
    """Set of (i, j), i < j, with minimum-image centre distance < r (numpy)."""
    n = len(x)
    i, j = np.triu_indices(n, 1)
    d = x[j] - x[i]
    d -= box * np.round(d / box)
    r2 = np.einsum("ij,ij->i", d, d)
    keep = r2 < r * r
    return {(int(a), int(b)) for a, b in zip(i[keep], j[keep])}, (i, j, np.sqrt(r2))


def borderline(info, r, rel=1e-9):
    i, j, dist = info
    near = np.abs(dist - r) < rel * r
    return {(int(a), int(b)) for a, b in zip(i[near], j[near])}


def config_points(seed, n, box, edge_frac):
    """Uniform points, a fraction of them within R of an edge or a corner (crossing the boundary)."""
    rng = np.random.default_rng(seed)
    x = rng.random((n, 2)) * box
    k = int(edge_frac * n)
    if k:
        side = rng.integers(0, 4, k)
        off = rng.random(k) * R
        ax = side % 2
        x[np.arange(k), ax] = np.where(side < 2, off, box[ax] - off)
        if k > 1:  # one disc near a corner
            x[0] = [0.3 * R, box[1] - 0.4 * R]
    return np.mod(x, box)


# ---- the list kernels alone (one NeighborList of NMAX discs per loop mode, compiled once) -----
NMAX = 64
SCAN_BLOCK = 4  # the block prefix sums in many blocks (NMAX discs, up to 256 cells)
# the list's loop modes: serial loops; parallel per-disc loops with the counting sorts and
# prefix sums in one thread (the CPU's parallel kernel); all parallel, in blocks (a GPU's)
MODES = ("serial", "parallel", "blocks")


class _Lists:
    def __init__(self):
        self.position = ti.Vector.field(2, ti.f64, NMAX)
        self.box = ti.Vector.field(2, ti.f64, ())
        self.slot_j = ti.field(ti.i32, NMAX * NMAX)  # room for up to NMAX slots per disc
        self.lists = {mode: neighbor.NeighborList(NMAX, RL, MODEL.skin, MODEL.dt, ti.f64,
                                                  mode == "serial", pair_capacity=NMAX, block=1,
                                                  blocks=mode == "blocks", scan_block=SCAN_BLOCK)
                      for mode in MODES}

    def pairs(self, x, box, capacity=None, slots=None, mode="blocks"):
        n = len(x)
        nl = self.lists[mode]
        xp = np.zeros((NMAX, 2))
        xp[:n] = x
        self.position.from_numpy(xp)
        self.box[None] = list(box)
        ncx, ncy = neighbor.grid_shape(box, RL, nl.max_cells)
        nl.bin(self.position, self.box, n, ncx, ncy)
        cap = nl.pb.capacity if capacity is None else capacity
        slots = NMAX if slots is None else slots
        total, most = nl.half_list(self.position, self.box, n, ncx, ncy, self.slot_j, slots,
                                   nl.pb, cap)
        if total > cap or most > slots:
            return (total, most), None
        pi = nl.pb.pair_i.to_numpy()[:total]
        pj = nl.pb.pair_j.to_numpy()[:total]
        return total, (pi, pj, nl.pair_start.to_numpy()[: n + 1], nl.cell_items.to_numpy()[:n],
                       nl.cell_of.to_numpy()[:n], (ncx, ncy),
                       nl.cell_start.to_numpy()[: ncx * ncy + 1])

    def jlist(self, mode):
        """The j-list of the last :meth:`pairs` list of NMAX discs: (jstart, pair ids)."""
        nl = self.lists[mode]
        nl._build_jlist(nl.pb)
        return nl.jstart.to_numpy(), nl.pb.jlist.to_numpy()[: nl.npairs[None]]


@pytest.fixture(scope="module")
def fields():
    return _Lists()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, NMAX),
       wx=st.floats(2.0, 6.5), wy=st.floats(2.0, 6.5), edge=st.sampled_from([0.0, 0.3, 1.0]),
       mode=st.sampled_from(MODES))
def test_half_list_equals_brute_force(fields, seed, n, wx, wy, edge, mode):
    box = np.array([wx * RL, wy * RL])
    x = config_points(seed, n, box, edge)
    total, out = fields.pairs(x, box, mode=mode)
    pi, pj, start, items, cell_of, (ncx, ncy), cell_start = out
    assert np.all(pi < pj)
    got = set(zip(pi.tolist(), pj.tolist()))
    assert len(got) == total  # no duplicates
    want, info = brute_pairs(x, box, RL)
    fuzzy = borderline(info, RL)
    assert got - fuzzy == want - fuzzy
    # grouped by i (CSR); the counting sort gives each cell's discs in increasing order
    assert np.array_equal(start, np.concatenate([[0], np.cumsum(np.bincount(pi, minlength=n))]))
    for i in range(n):
        assert np.all(pi[start[i]:start[i + 1]] == i)
    assert np.array_equal(items, np.argsort(cell_of, kind="stable"))
    counts = np.bincount(cell_of, minlength=ncx * ncy)
    assert np.array_equal(cell_start, np.concatenate([[0], np.cumsum(counts)]))
    assert (ncx == 1 or ncx >= 3) and (ncy == 1 or ncy >= 3)


@pytest.mark.parametrize("n", [2, 5, 17, NMAX])
def test_list_modes_give_the_same_list(fields, n):
    """The block mode's atomic counts, block prefix sums (over many blocks here) and sorted
    scatters give the serial list's cells, pairs and j-list entry for entry, as the parallel
    mode's per-disc loops do."""
    box = np.array([5.3 * RL, 4.1 * RL])  # 5 x 4 cells
    x = config_points(5 + n, n, box, 0.3)
    lists = {}
    for mode in MODES:
        total, out = fields.pairs(x, box, mode=mode)
        fields.lists[mode].npairs[None] = total
        lists[mode] = (total, out, fields.jlist(mode))
    total, out, (jstart, jl) = lists["serial"]
    assert total > 0 or n == 2
    for mode in ("parallel", "blocks"):
        total_m, out_m, (jstart_m, jl_m) = lists[mode]
        assert total_m == total, mode
        for a, b in zip(out, out_m, strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b)), mode
        assert np.array_equal(jstart, jstart_m) and np.array_equal(jl, jl_m), mode
    pj = out[1]  # the j-list: the pairs grouped by their second disc, in pair order
    assert np.array_equal(jl, np.argsort(pj, kind="stable"))
    assert np.array_equal(jstart, np.concatenate([[0], np.cumsum(np.bincount(pj, minlength=NMAX))]))


def test_sort_range_sorts_each_segment():
    """The parallel list's per-cell / per-disc sort, on segments in any order (this process
    runs one thread, so the list's atomic scatters above arrive already sorted)."""
    rng = np.random.default_rng(11)
    sizes = rng.integers(0, 9, 200)
    start = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int32)
    values = rng.integers(0, 50, int(start[-1])).astype(np.int32)  # repeats too
    a = ti.field(ti.i32, len(values))
    a.from_numpy(values)

    @ti.kernel
    def sort_segments(a: ti.template(), start: ti.types.ndarray()):
        for c in range(start.shape[0] - 1):
            neighbor._sort_range(a, start[c], start[c + 1])

    sort_segments(a, start)
    want = np.concatenate([np.sort(values[lo:hi]) for lo, hi in zip(start[:-1], start[1:])])
    assert np.array_equal(a.to_numpy(), want)


@pytest.mark.parametrize("mode", MODES)
def test_overflow_is_reported_not_truncated(fields, mode):
    rng = np.random.default_rng(3)
    box = np.array([3.0 * RL, 3.0 * RL])
    x = rng.random((40, 2)) * box
    total, out = fields.pairs(x, box, mode=mode)
    assert out is not None and total > 10
    (total2, most), out2 = fields.pairs(x, box, capacity=10, mode=mode)
    assert out2 is None and total2 == total
    # the per-disc scratch slots: a full one is reported with the count it needed
    per_disc = np.bincount(out[0], minlength=40)
    (total3, most3), out3 = fields.pairs(x, box, slots=int(per_disc.max()) - 1, mode=mode)
    assert out3 is None and total3 == total and most3 == per_disc.max()
    total4, out4 = fields.pairs(x, box, slots=int(per_disc.max()), mode=mode)
    assert out4 is not None and total4 == total


def test_grid_shape():
    assert neighbor.grid_shape((2.9 * RL, 10.5 * RL), RL, (100, 100)) == (1, 10)
    assert neighbor.grid_shape((3.0 * RL, 2.0 * RL), RL, (100, 100)) == (3, 1)
    assert neighbor.grid_shape((50 * RL, 50 * RL), RL, (7, 100)) == (7, 50)
    # the 3x3 stencil is only valid with 1 or >= 3 cells per axis: a cap must never give 2
    for cap in range(1, 6):
        for w in (2.5, 3.5, 6.0, 20.0):
            for nc in neighbor.grid_shape((w * RL, w * RL), RL, (cap, cap)):
                assert nc == 1 or nc >= 3, (cap, w, nc)


# ---- through the Simulation -------------------------------------------------------------------
NS = 24


def sim_pairs(sim):
    k = int(sim.nl.npairs[None])
    pid = sim.particle_id.to_numpy()
    a = pid[sim.nl.pb.pair_i.to_numpy()[:k]]
    b = pid[sim.nl.pb.pair_j.to_numpy()[:k]]
    got = set(zip(np.minimum(a, b).tolist(), np.maximum(a, b).tolist()))
    assert len(got) == k
    return got


@pytest.fixture(scope="module")
def sim():
    rng = np.random.default_rng(0)
    box = np.array([5.0 * RL, 5.0 * RL])
    return Simulation(CFG, rng.random((NS, 2)) * box, box, warn=lambda *a: None)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), wx=st.floats(2.0, 5.0), wy=st.floats(2.0, 5.0),
       edge=st.sampled_from([0.0, 0.5]))
def test_simulation_pairs_equal_brute_force(sim, seed, wx, wy, edge):
    box = np.array([wx * RL, wy * RL])
    x = config_points(seed, NS, box, edge)
    sim.set_state(fresh_state(x, box))
    want, info = brute_pairs(x, box, RL)
    fuzzy = borderline(info, RL)
    assert sim_pairs(sim) - fuzzy == want - fuzzy


def test_pairs_after_shrink_and_sorted_rebuild(sim, random_discs):
    rng = np.random.default_rng(7)
    box = np.array([8.0 * RL, 7.5 * RL])
    x = random_discs(NS, box, R, 2.05 * R, rng)
    v = rng.normal(0, 2e-4, (NS, 2))
    sim.set_state(fresh_state(x, box, v))
    sim.set_servo(None)
    sim.set_rate((-800.0, -600.0))
    rebuilds0 = sim.nl.rebuilds
    for _ in range(12):
        sim.run(100)
        st_ = sim.state()
        # Verlet guarantee: every pair now within the cut-off is in the list built earlier
        within_cut, _ = brute_pairs(st_.position, st_.box, MODEL.r_cut)
        assert within_cut <= sim_pairs(sim)
    assert np.all(st_.box < box * 0.95)
    assert sim.nl.rebuilds > rebuilds0
    before = sim.state()
    sim._rebuild(sort=True)
    after = sim.state()
    pid = sim.particle_id.to_numpy()
    assert sorted(pid.tolist()) == list(range(NS))
    np.testing.assert_array_equal(before.position, after.position)
    np.testing.assert_array_equal(before.velocity, after.velocity)
    want, info = brute_pairs(after.position, after.box, RL)
    fuzzy = borderline(info, RL)
    assert sim_pairs(sim) - fuzzy == want - fuzzy
    sim.set_rate((0.0, 0.0))


def test_pairs_when_box_grows_past_initial_grid(random_discs):
    """A Simulation built in a small box (grid capped at 2 cells) must still find all pairs
    after set_state with a larger box (neighbor.grid_shape caps to 2 cells, the stencil is then 1)."""
    rng = np.random.default_rng(11)
    box0 = np.array([2.5 * RL, 2.5 * RL])
    s = Simulation(CFG, random_discs(4, box0, R, 2.05 * R, rng), box0, warn=lambda *a: None)
    box = np.array([6.0 * RL, 6.0 * RL])
    x = rng.random((4, 2)) * box
    x[0] = [0.5 * box[0] - 0.05 * R, 0.5 * box[1]]  # in cell 0 of 2 ...
    x[1] = x[0] + [2.1 * R, 0.0]  # ... and its contact in cell 1: missed by a 1-cell stencil
    x = np.mod(x, box)
    s.set_state(fresh_state(x, box))
    want, _ = brute_pairs(x, box, RL)
    assert (0, 1) in want
    assert sim_pairs(s) == want


def test_scratch_slots_grow_instead_of_truncating(sim):
    """A rebuild whose discs have more partners than the list build's scratch slots hold grows
    the slots and still lists every pair (never a silent truncation)."""
    rng = np.random.default_rng(5)
    box = np.array([3.0 * RL, 3.0 * RL])
    x = rng.random((NS, 2)) * box  # 24 discs in 9 list radii^2: several partners each
    sim.set_state(fresh_state(x, box))
    want = sim_pairs(sim)
    sim.nl.slots = 1
    sim.nl.slot_j = ti.field(ti.i32, NS)
    sim._rebuild(sort=False)
    per_disc = np.diff(sim.nl.pair_start.to_numpy())
    assert per_disc.max() > 1 and sim.nl.slots > per_disc.max()
    assert sim_pairs(sim) == want


def test_pair_buffer_grows_instead_of_truncating():
    """A rebuild that finds more pairs than the pair buffer holds replaces it by a larger one
    (counted in ``grows``), lists every pair and still carries the tangential history across."""
    rng = np.random.default_rng(8)
    big = np.array([8.0 * RL, 8.0 * RL])
    sim = Simulation(CFG.replace(numerics={"pair_capacity": 1}), rng.random((NS, 2)) * big, big,
                     warn=lambda *a: None)  # ~14 pairs: the 64-pair minimum buffer holds them
    capacity, grows = sim.nl.pb.capacity, sim.nl.grows
    box = np.array([3.0 * RL, 3.0 * RL])
    x = rng.random((NS, 2)) * box  # ~100 pairs
    want, info = brute_pairs(x, box, RL)
    assert len(want) > capacity
    touching, _ = brute_pairs(x, box, 1.95 * R)  # overlaps > 0.05 R: the stretches below stick
    hp = np.array(sorted(touching))[::2]  # fewer than the buffer holds: it grows in the build
    assert 5 < len(hp) < capacity
    d = x[hp[:, 1]] - x[hp[:, 0]]
    d -= box * np.round(d / box)
    t = np.stack([-d[:, 1], d[:, 0]], 1) / np.linalg.norm(d, axis=1)[:, None]
    hd = 1e-6 * R * (1 + np.arange(len(hp)))[:, None] * t  # a different stretch for each contact
    sim.set_state(State(position=x, velocity=np.zeros((NS, 2)), angular_velocity=np.zeros(NS),
                        box=box, rate=np.zeros(2), history_pairs=hp, history_displacement=hd))
    assert sim.nl.grows > grows and sim.nl.pb.capacity > len(want)
    fuzzy = borderline(info, RL)
    assert sim_pairs(sim) - fuzzy == want - fuzzy
    got_pairs, got_disp = sim.history()
    np.testing.assert_array_equal(got_pairs, hp)
    np.testing.assert_allclose(got_disp, hd, rtol=1e-12, atol=0)
