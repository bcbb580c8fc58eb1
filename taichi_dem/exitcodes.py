"""Exit codes of the ``taichi-dem`` commands (what shell scripts and ``taichi-dem sweep`` read).

* 0 ``OK``: done.
* 1 ``FAILED``: finished, but not everything succeeded (a sweep with failed runs, a study with
  failed settings); the output says which.
* 2 ``BAD_INPUT``: refused before any compute: a bad config, sweep file or argument, a missing or
  foreign file, an output that cannot be written, a resume with a changed config.
* 3 ``SIMULATION``: the run stopped on a blow-up (NaN, too fast, overlap guard); the last good
  state is in ``OUT/last_good_state.npz``, the run file keeps every snapshot before it.
* 4 ``WRITE_FAILED``: writing the output failed (a full disk, a quota); the run file keeps every
  complete snapshot and ``taichi-dem run CONFIG --out DIR --resume`` continues once there is room.
"""

OK = 0
FAILED = 1
BAD_INPUT = 2
SIMULATION = 3
WRITE_FAILED = 4
