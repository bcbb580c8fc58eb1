"""Subprocess helper for tests/test_protocol.py: an oedometer run that SIGKILLs itself mid-load-step.

usage: python _protocol_worker.py killafter CONFIG OUT K [SKIP]

Runs ``Oedometer(CONFIG, OUT)`` and, once K snapshots have been written, lets SKIP (default 0)
``Simulation.run`` calls pass, lets the next one advance half of its steps and then kills the
process with SIGKILL (no clean-up, no close of the run file): the steps since the last snapshot
are lost, as in a real crash. Killing from inside makes the kill point deterministic (an
external kill would land at a random step). After a load-step snapshot the first run call is
its hold test (before its row is written), the second one the next load step.
"""

from __future__ import annotations

import os
import signal
import sys

from taichi_dem import config as config_mod
from taichi_dem.protocol.oedometer import Oedometer


def killafter(config: str, out: str, k: int, skip: int = 0) -> None:
    cfg = config_mod.load(config)
    job = Oedometer(cfg, out, mode="new", quiet=True, render=False)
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


if __name__ == "__main__":
    if sys.argv[1] == "killafter":
        killafter(sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]) if len(sys.argv) > 5 else 0)
    else:
        raise SystemExit(__doc__)
