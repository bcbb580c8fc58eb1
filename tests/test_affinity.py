"""Thread placement of the persistent kernel's team (engine/affinity.py): telling the pool workers
from the other threads by the CPU time they gained in a drill, choosing distinct CPUs, and this
process's own threads read from /proc. The pinning of a real team is checked in the two-thread
process of tests/test_determinism.py."""

import os
import threading
import time

import pytest

from taichi_dem.engine import affinity

MS = 1_000_000


def test_the_two_threads_that_ran_the_drill_are_the_workers():
    before = {1: 0, 7: 5 * MS, 8: 9 * MS, 9: 0, 10: 3 * MS}
    after = {1: 1 * MS, 7: 24 * MS, 8: 29 * MS, 9: 0, 10: 3 * MS, 11: 0}  # 11: new, idle
    assert affinity.pick_workers(before, after, 20 * MS, 2, exclude={1}) == [7, 8]


def test_workers_found_on_a_loaded_machine():
    """Another process took CPU time from the drill: the members ran a fraction of its wall
    time, still far more than the idle threads."""
    before = {7: 0, 8: 0, 9: 0, 10: 0}
    after = {7: 9 * MS, 8: 6 * MS, 9: MS // 2, 10: 0}
    assert affinity.pick_workers(before, after, 40 * MS, 2) == [7, 8]


def test_workers_that_cannot_be_told_apart_are_not_guessed():
    before = {7: 0, 8: 0, 9: 0}
    # a third thread busy beside the drill: which two are the team's is not known
    msg = affinity.pick_workers(before, {7: 20 * MS, 8: 19 * MS, 9: 5 * MS}, 20 * MS, 2)
    assert isinstance(msg, str) and "10x any other" in msg and "[20.0, 19.0, 5.0]" in msg
    # one member barely ran
    msg = affinity.pick_workers(before, {7: 20 * MS, 8: MS // 10, 9: 0}, 20 * MS, 2)
    assert isinstance(msg, str) and msg.startswith("the 2 busiest threads of the drill (20.0 ms)")
    # fewer threads than members, and the excluded calling thread does not count even if busy
    assert isinstance(affinity.pick_workers({7: 0}, {7: 20 * MS}, 20 * MS, 2), str)
    assert isinstance(affinity.pick_workers(before, {7: 20 * MS, 8: 0, 9: 0}, 20 * MS, 2,
                                            exclude={7}), str)


def test_placement_keeps_distinct_cpus_and_separates_shared_ones():
    assert affinity.placement([3, 1], {0, 1, 2, 3}) == [3, 1]  # the OS's spread is kept
    assert affinity.placement([1, 1], {0, 1, 2, 3}) == [0, 1]  # queued on one CPU: separated
    assert affinity.placement([5, 1], {0, 1}) == [0, 1]  # last ran outside the allowed set
    assert affinity.placement([None, 1], {2, 4}) == [2, 4]
    assert affinity.placement([0, 1, 2], {0, 1}) == "3 workers but 2 CPUs allowed"


def test_this_process_threads_and_their_cpu_times():
    if not os.path.isdir(affinity.TASKS):
        pytest.skip("no /proc/self/task here")
    spent, stop = threading.Event(), threading.Event()
    box = {}

    def spin():
        # Spin on the thread's own CPU clock, not the wall clock: on a loaded machine (CI runs
        # the tests in parallel workers) 20 ms of wall time can be 8 ms of CPU time.
        box["tid"] = threading.get_native_id()
        t0, wall_end = time.thread_time(), time.perf_counter() + 10.0
        while time.thread_time() - t0 < 0.02 and time.perf_counter() < wall_end:
            pass
        box["cpu_s"] = time.thread_time() - t0
        spent.set()
        stop.wait(10)

    before = affinity.thread_cpu_times()
    assert os.getpid() in before
    t = threading.Thread(target=spin)
    t.start()
    assert spent.wait(20)
    mid = affinity.thread_cpu_times()  # the thread is alive here, its 20 ms of CPU spent
    stop.set()
    t.join()
    assert box["tid"] in mid and mid[box["tid"]] >= 10_000_000, (box, mid)
    assert affinity.last_cpu(os.getpid()) in os.sched_getaffinity(0)
    assert affinity.last_cpu(2 ** 31 - 1) is None  # no such thread
