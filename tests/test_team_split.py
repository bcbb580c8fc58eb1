"""The persistent team's adaptive split (engine/persistent.py, ``backend.balance``).

Two claims: the rule of :meth:`Team.rebalance` (unit tests on given waits, in this process's
one-thread runtime, where a Team is just its fields), and, on a real team of two in a
subprocess, that a member made slower (``Team.drag``, fault injection) gets a smaller slice of
every split phase while the results stay bitwise those of the serial kernel.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import taichi as ti

from taichi_dem.engine import persistent
from taichi_dem.engine.persistent import BALANCE_EVERY, BALANCED, DEAD_SPINS, MIN_SHARE, Team


_kernels = {}


def rebalanced(team: Team, waits) -> np.ndarray:
    """The team's fractions after one rebalance with ``waits`` (members x phases) spins."""
    if id(team) not in _kernels:  # one kernel a team (a kernel compiles once)

        @ti.kernel
        def once():
            team.rebalance()

        _kernels[id(team)] = (team, once)
    team.waited.from_numpy(np.asarray(waits, dtype=np.int64))
    _kernels[id(team)][1]()
    assert not team.waited.to_numpy().any()  # the waits restart
    return team.split()


def big(d):
    """A wait difference well outside the dead zone."""
    return 100 * DEAD_SPINS * BALANCE_EVERY * d


def test_the_member_that_waited_more_gets_more():
    team = Team(2, balance=True)
    b = rebalanced(team, [[big(1), 0, 0], [0, big(1), 0]])  # phase 2: within the dead zone
    assert b[0, 1] == 0.5 + persistent.MOVE_START  # member 0 was faster in phase 0
    assert b[1, 1] == 0.5 - persistent.MOVE_START  # member 1 in phase 1
    assert b[2, 1] == 0.5
    assert (b[:, 0] == 0).all() and (b[:, 2] == 1).all()


def test_the_dead_zone_moves_nothing():
    team = Team(2, balance=True)
    d = DEAD_SPINS * BALANCE_EVERY
    b = rebalanced(team, [[d, 0, 0], [0, d, 0]])
    assert (b[:, 1] == 0.5).all()


def test_the_move_grows_while_its_sign_holds_and_halves_when_it_flips():
    team = Team(2, balance=True)
    moves = []
    last = 0.5
    for _ in range(4):
        now = rebalanced(team, [[big(1)] * BALANCED, [0] * BALANCED])[0, 1]
        moves.append(now - last)
        last = now
    m = persistent.MOVE_START
    assert moves == pytest.approx([m, 1.5 * m, 2.25 * m, 3.375 * m], rel=1e-12)
    now = rebalanced(team, [[0] * BALANCED, [big(1)] * BALANCED])[0, 1]  # flipped
    assert now - last == pytest.approx(-0.5 * 3.375 * m, rel=1e-12)


def test_moves_stay_between_their_limits_and_slices_keep_a_floor():
    team = Team(2, balance=True)
    for _ in range(200):  # member 0 always faster: its slice grows to 1 - the floor, no further
        b = rebalanced(team, [[big(1)] * BALANCED, [0] * BALANCED])
    assert team.move.to_numpy()[:, 1].max() == persistent.MOVE_MAX
    assert b[:, 1] == pytest.approx(1 - MIN_SHARE / 2)
    for _ in range(400):  # and the other way, to the floor of member 0
        b = rebalanced(team, [[0] * BALANCED, [big(1)] * BALANCED])
    assert b[:, 1] == pytest.approx(MIN_SHARE / 2)
    for _ in range(40):  # alternating signs: the move shrinks to its least
        for sign in (1, -1):
            rebalanced(team, [[big(max(sign, 0))] * BALANCED, [big(max(-sign, 0))] * BALANCED])
    assert team.move.to_numpy()[:, 1].min() == persistent.MOVE_MIN


def test_three_members_keep_ordered_slices_of_at_least_the_floor():
    team = Team(3, balance=True)
    rng = np.random.default_rng(5)
    for _ in range(300):
        b = rebalanced(team, rng.integers(0, big(3), (3, BALANCED)))
        widths = np.diff(b, axis=1)
        assert (widths >= MIN_SHARE / 3 - 1e-12).all()
        assert (b[:, 0] == 0).all() and (b[:, 3] == 1).all()
    # the slowest member (2: it never waits) ends with the least
    team.equal_split()
    for _ in range(200):
        b = rebalanced(team, [[big(2)] * BALANCED, [big(2)] * BALANCED, [0] * BALANCED])
    widths = np.diff(b, axis=1)
    assert widths[:, 2] == pytest.approx(MIN_SHARE / 3)


def test_without_balance_the_slices_are_the_equal_shares():
    team = Team(2)

    @ti.kernel
    def slices(total: ti.i32) -> ti.types.vector(4, ti.i32):
        a = team.slice(1, 0, total)
        b = team.slice(1, 1, total)
        return ti.Vector([a[0], a[1], b[0], b[1]])

    team.bounds[1, 1] = 0.9  # ignored without balance
    assert slices(1001).to_numpy().tolist() == [0, 500, 500, 1001]


_SCRIPT = r"""
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from taichi_dem.engine import backend
backend.init("cpu", 2, "f64")
import test_persistent as tp
from taichi_dem import config
from taichi_dem.engine.controller import rate_cap
from taichi_dem.engine.simulation import Simulation

def run(kernel, balance, drag):
    cfg = config.Config().replace(backend={"kernel": kernel, "threads": 2, "balance": balance},
                                  numerics={"chunk": 100, "sort_every": 2})
    warned = []
    sim = Simulation(cfg, *tp.dense(n=600), warn=warned.append)
    if kernel == "persistent":
        sim.team.drag = drag  # compile time: before the first run
    p_ext = 0.1 * sim.model.pressure_scale
    sim.set_servo(p_ext, rate_cap(p_ext, sim.model.mass, cfg.controller.max_inertial_number))
    sim.run(800)
    st = sim.state()
    out = {"kernel": sim.kernel, "warned": warned, "rebuilds": sim.nl.rebuilds,
           "bits": [getattr(st, k).tobytes().hex() for k in
                    ("position", "velocity", "angular_velocity", "box", "history_pairs",
                     "history_displacement")]}
    if sim.kernel == "persistent":
        out["split"] = sim.team.split().tolist()
    return out

print(json.dumps({"serial": run("serial", "adaptive", (0, 0)),
                  "dragged": run("persistent", "adaptive", (1, 300)),
                  "equal": run("persistent", "equal", (1, 300))}))
"""


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs 2 CPUs for a 2-thread team")
def test_a_slower_member_gets_less_work_and_no_bit_changes():
    here = os.path.dirname(os.path.abspath(__file__))
    res = subprocess.run([sys.executable, "-c", _SCRIPT, here], capture_output=True, text=True,
                         timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    got = json.loads(res.stdout.strip().splitlines()[-1])
    ref = got["serial"]
    assert ref["kernel"] == "serial" and ref["rebuilds"] >= 3
    for name in ("dragged", "equal"):
        run = got[name]
        assert run["kernel"] == "persistent", run["warned"]  # no fallback
        assert run["bits"] == ref["bits"], name  # who computes what changes no bit
        assert run["rebuilds"] == ref["rebuilds"]
    # member 1 ran 300 rounds of a multiply-add an item of each split phase (~0.3 us, more
    # than the item's own work): member 0 took most of each
    split = np.array(got["dragged"]["split"])
    assert (split[:, 1] > 0.6).all(), split
    assert (np.array(got["equal"]["split"])[:, 1] == 0.5).all()
