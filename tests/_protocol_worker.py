"""Subprocess helper for tests/test_protocol*.py: oedometer runs that SIGKILL themselves
mid-load-step, or pause for a reader.

usage: python _protocol_worker.py killafter CONFIG OUT K [SKIP] [render]
       python _protocol_worker.py pauseafter CONFIG OUT K1,K2,...

killafter runs ``Oedometer(CONFIG, OUT)`` (frames and figures off unless ``render``) and, once K
snapshots have been written, lets SKIP (default 0) ``Simulation.run`` calls pass, lets the next
one advance half of its steps and then kills the process with SIGKILL (no clean-up, no close of
the run file): the steps since the last snapshot are lost, as in a real crash. Killing from
inside makes the kill point deterministic (an external kill would land at a random step). After
a load-step snapshot the first run call is its hold test (before its row is written), the second
one the next load step.

pauseafter runs it and, after writing snapshot number K of the list, prints ``paused K`` and
waits for a line on stdin before going on: a reader can open the live file at known points
(events, not deadlines).
"""

from __future__ import annotations

import os
import signal
import sys

from taichi_dem import config as config_mod
from taichi_dem.protocol.oedometer import Oedometer


def killafter(config: str, out: str, k: int, skip: int = 0, render: bool = False) -> None:
    cfg = config_mod.load(config)
    job = Oedometer(cfg, out, mode="new", quiet=True, render=render)
    written = {"n": 0}
    orig_snapshot = job._snapshot

    def snapshot(kind):
        res = orig_snapshot(kind)
        written["n"] += 1
        if written["n"] == k:
            sim = job.sim
            orig_run = sim.run
            calls = {"n": 0}

            def run(steps, stop_when_calm=False):
                calls["n"] += 1
                if calls["n"] <= skip:
                    return orig_run(steps, stop_when_calm)
                orig_run(max(1, steps // 2), stop_when_calm)
                sys.stdout.flush()
                os.kill(os.getpid(), signal.SIGKILL)

            sim.run = run
        return res

    job._snapshot = snapshot
    job.run()
    raise SystemExit("the run finished before the kill point")


def pauseafter(config: str, out: str, points: list[int]) -> None:
    cfg = config_mod.load(config)
    job = Oedometer(cfg, out, mode="new", quiet=True, render=False)
    written = {"n": 0}
    orig_snapshot = job._snapshot

    def snapshot(kind):
        res = orig_snapshot(kind)
        written["n"] += 1
        if written["n"] in points:
            print(f"paused {written['n']}", flush=True)
            sys.stdin.readline()
        return res

    job._snapshot = snapshot
    job.run()


if __name__ == "__main__":
    if sys.argv[1] == "killafter":
        rest = sys.argv[5:]
        killafter(sys.argv[2], sys.argv[3], int(sys.argv[4]),
                  skip=int(next((a for a in rest if a.isdigit()), 0)), render="render" in rest)
    elif sys.argv[1] == "pauseafter":
        pauseafter(sys.argv[2], sys.argv[3], [int(k) for k in sys.argv[4].split(",")])
    else:
        raise SystemExit(__doc__)
