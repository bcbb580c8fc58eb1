"""Every ``taichi-dem bench`` mode runs (a smoke run at tiny N): the JSON rows have their keys and
sane values. Speed itself is measured by the benchmark commands, never asserted here. The LAMMPS
mode is tests/test_bench_lammps.py (it needs lmp); --calibrate is tests/test_cost.py."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from taichi_dem.tools import bench_cells, bench_render

CLI = [sys.executable, "-m", "taichi_dem.cli", "bench"]


def _rows(args) -> list[dict]:
    res = subprocess.run(CLI + args + ["--json"], capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    return [json.loads(line) for line in res.stdout.splitlines() if line.startswith("{")]


def test_engine_rows_for_every_kernel_and_thread_count():
    # 2 threads: the persistent kernel's team really has two threads (1 thread is the same loop)
    rows = _rows(["--n", "150", "--steps", "20", "--relax", "200", "--threads", "2",
                  "--kernel", "all"])
    assert [(r["threads"], r["kernel_asked"]) for r in rows] == [
        (2, k) for k in ("serial", "parallel", "persistent")]
    for r in rows:
        assert r["what"] == "engine" and r["n"] == 150 and r["steps"] == 20
        assert r["kernel"] in ("serial", "parallel", "persistent")  # persistent may fall back
        assert r["particle_steps_per_s"] == pytest.approx(150 * r["steps_per_s"], rel=1e-12)
        assert r["us_per_step"] == pytest.approx(1e6 / r["steps_per_s"], rel=1e-12)
        assert r["particle_steps_per_s"] > 0 and r["compile_s"] > 0
        assert 0.3 < r["packing_fraction"] < 0.95 and 2.0 < r["mean_contacts"] < 6.5
        assert r["pairs_listed"] >= r["mean_contacts"] * 150 / 2  # every contact is listed
        assert r["dt_s"] > 0 and r["rebuilds_per_1000_steps"] >= 0
        # what was measured, and when: the checkout's commit (None for an installed copy)
        assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d UTC", r["date"])
        assert r["commit"] is None or re.fullmatch(r"[0-9a-f]{7,40}(\+dirty)?", r["commit"])


def test_engine_rows_of_the_loose_scene_and_where_it_is_refused(capsys):
    (r,) = _rows(["--n", "150", "--steps", "20", "--relax", "100", "--threads", "1",
                  "--kernel", "serial", "--scene", "loose"])
    assert r["scene"] == "loose" and r["n"] == 150 and r["particle_steps_per_s"] > 0
    assert r["packing_fraction"] < 0.3  # the loose start, not the dense packing (~0.84)
    from taichi_dem.cli import main

    for flags in (["--what", "lammps"], ["--calibrate", "x.json"]):
        assert main(["bench", "--n", "100", "--scene", "loose", *flags]) == 2  # before compute
        assert "--scene loose is for --what engine, phases or profile" in capsys.readouterr().err


def test_profile_rows_per_task_and_precision(capsys):
    """--what profile: Taichi's kernel profiler on the parallel kernel with its block sums
    (--sums blocks), f64 and f32 from the same relaxed state; the step without a measurement
    launches on 9 steps of 10 (controller.interval), the measuring one on the tenth, the
    shares add to one, and the tasks' time fits inside the wall time."""
    rows = _rows(["--what", "profile", "--n", "150", "--steps", "30", "--relax", "100",
                  "--threads", "1", "--kernel", "parallel", "--precision", "f64", "f32",
                  "--sums", "blocks"])
    for precision in ("f64", "f32"):
        mine = [r for r in rows if r["precision"] == precision]
        tasks = [r for r in mine if r["task"] != "(wall)"]
        (wall,) = [r for r in mine if r["task"] == "(wall)"]
        assert all(r["what"] == "profile" and r["kernel"] == "parallel" and r["n"] == 150
                   and r["steps"] == 30 and r["arch"] == "cpu" for r in mine)
        assert all(r["sums"] == "blocks" for r in mine)
        plain = [r for r in tasks if r["task"].startswith("_step_parallel_c")]
        summed = [r for r in tasks if r["task"].startswith("_step_parallel_summed_c")]
        assert len(plain) >= 3 and all(r["launches_per_step"] == pytest.approx(0.9) for r in plain)
        assert len(summed) >= 6 and all(r["launches_per_step"] == pytest.approx(0.1) for r in summed)
        assert sum(r["share"] for r in tasks) == pytest.approx(1.0, rel=1e-9)
        assert all(r["us_per_step"] >= 0 for r in tasks)
        assert sum(r["us_per_step"] for r in tasks) == pytest.approx(wall["tasks_us_per_step"])
        assert 0 < wall["tasks_us_per_step"] <= wall["us_per_step"]
    from taichi_dem.cli import main

    assert main(["bench", "--what", "cells", "--precision", "f32"]) == 2  # before compute
    assert "--precision f32 is for --what engine or profile" in capsys.readouterr().err


def test_estimate_rows():
    rows = _rows(["--what", "estimate", "--n", "150", "--steps", "50", "--threads", "1",
                  "--kernel", "serial"])
    (r,) = rows
    assert r["what"] == "estimate" and r["n"] == 150 and r["kernel"] == "serial"
    assert r["us_per_step_measured"] > 0 and r["us_per_step_model"] > 0
    assert r["ratio_to_model"] == pytest.approx(r["us_per_step_measured"] / r["us_per_step_model"], rel=1e-9)
    assert r["pairs_per_disc"] > 0 and r["start_up_s"] > 0
    # the median of 10 blocks of 5 steps: never above the slowest block, which the mean includes
    assert r["us_per_step_measured"] * 5e-6 <= r["slowest_block_s"] * (1 + 1e-9)
    assert r["us_per_step_mean"] * 50e-6 >= r["slowest_block_s"]


def test_cells_and_render_rows():
    (c,) = bench_cells.bench_cells(sizes=(400,), repeat=1, nx_max=400)
    assert c["what"] == "cells" and c["n_discs"] > 300 and c["n_cells"] > 0
    assert c["find_cells_s"] > 0 and c["find_cells_peak_MiB"] > 0
    assert c["networkx_faces"] == c["faces"]  # the independent count agrees (networkx in the test extra)
    rows = bench_render.bench_render(n=300, n_contacts=500, size=200, repeats=1,
                                     candidates=("numpy", "png"))
    assert [r["renderer"] for r in rows] == ["numpy", "png"]
    # the bench packing is a lattice cut to about n discs
    assert all(250 < r["n"] <= 300 and r["contacts"] == 500 and r["size"] == 200
               and r["ms_per_frame"] > 0 for r in rows)


def test_sweep_benchmark_lays_out_the_runs_as_the_sweep_hands_them_out():
    """bench_sweep's overhead per run subtracts the longest worker chain of the runs' own walls,
    handed out in order to the worker that frees first."""
    from taichi_dem.tools.bench_sweep import list_schedule

    assert list_schedule([188.0, 195.0, 220.0, 224.0], 2) == (419.0, 2)  # 195 + 224
    assert list_schedule([5.0, 1.0, 1.0, 1.0], 2) == (5.0, 1)
    assert list_schedule([1.0, 1.0, 1.0], 1) == (3.0, 3)
    assert list_schedule([2.0, 3.0], 4) == (3.0, 1)


def test_sweep_benchmark_rounds_rotate_the_phases_and_report_medians():
    """``--rounds K``: every phase takes each place in the order (sequential, bare, sweep
    rotated); the reported numbers are the medians over the rounds; bad counts are refused."""
    from taichi_dem.tools import bench_sweep as bs

    orders = bs.phase_orders(4)
    assert orders[:3] == [("sequential", "bare", "sweep"), ("bare", "sweep", "sequential"),
                          ("sweep", "sequential", "bare")] and orders[3] == orders[0]
    for k in range(3):
        assert {o[k] for o in orders[:3]} == set(bs.PHASES)
    rounds = [{key: float(v) for key in bs.MEDIAN_KEYS} for v in (1.9, 1.3, 2.1)]
    rounds[1]["speedup"] = 5.0
    med = bs.medians(rounds)
    assert med["speedup"] == 2.1 and med["bare_speedup"] == 1.9 and set(med) == set(bs.MEDIAN_KEYS)
    with pytest.raises(ValueError, match="rounds = 0"):
        bs.bench_sweep(Path("/nonexistent/never-written"), rounds=0)
    assert not Path("/nonexistent/never-written").exists()


def test_side_by_side_runs_k_processes_at_a_time_and_raises_on_failure(tmp_path):
    """The bare phase of bench_sweep: at most ``workers`` processes at once, the next started when
    one ends, each one's wall returned; a failing command raises."""
    import subprocess
    import sys

    from taichi_dem.tools.bench_sweep import side_by_side

    log = tmp_path / "log"
    # each process appends its start and end (with the count of running ones seen at start)
    code = ("import os, sys, time; p = sys.argv[1]; n = len(os.listdir(p)); "
            "open(os.path.join(p, sys.argv[2]), 'w').close(); time.sleep(float(sys.argv[3])); "
            "os.remove(os.path.join(p, sys.argv[2])); print(n, file=open(sys.argv[4], 'a'))")
    live = tmp_path / "live"
    live.mkdir()
    cmds = [[sys.executable, "-c", code, str(live), f"r{k}", str(d), str(log)]
            for k, d in enumerate([0.6, 0.2, 0.2, 0.2])]
    wall, walls = side_by_side(cmds, 2)
    seen = [int(x) for x in log.read_text().split()]
    assert len(seen) == 4 and max(seen) <= 1  # never more than one other running at a start
    assert walls[0] >= 0.6 and all(w >= 0.2 for w in walls[1:])
    assert max(walls) <= wall < sum(walls)  # they overlapped, none cut short
    with pytest.raises(subprocess.CalledProcessError):
        side_by_side([[sys.executable, "-c", "raise SystemExit(3)"]], 2)


@pytest.mark.parametrize("args, key", [(["--reps", "0"], "--reps 0"), (["--threads", "1"], "--threads 1"),
                                       (["--n", "1"], "--n 1"), (["--relax", "-5"], "--relax -5")])
def test_team_probe_refuses_bad_arguments_before_any_compute(args, key, capsys):
    from taichi_dem.tools import bench_team

    with pytest.raises(SystemExit) as exc:
        bench_team.main(args)
    assert exc.value.code == 2 and key in capsys.readouterr().err
