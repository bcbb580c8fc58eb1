"""The bench report tables (tools/bench_table.py) from synthetic saved rows."""

import json

import pytest

from taichi_dem.tools import bench_table


def _engine(n, threads, kernel, rate, scene="dense"):
    return {"what": "engine", "scene": scene, "n": n, "threads": threads, "kernel": kernel,
            "particle_steps_per_s": rate, "pairs_listed": int(2.5 * n)}


def _write(path, rows, banner=True):
    lines = ["[Taichi] version 1.7.4, llvm 15.0.4"] if banner else []
    path.write_text("\n".join(lines + [json.dumps(r) for r in rows]) + "\n")
    return path


def test_engine_table_names_the_fastest_kernel_per_thread_count(tmp_path):
    rows = [_engine(1000, 1, "serial", 10e6), _engine(1000, 1, "persistent", 8e6),
            _engine(1000, 2, "serial", 9e6), _engine(1000, 2, "persistent", 15e6),
            _engine(1000, 2, "parallel", 3e6),
            _engine(50000, 1, "serial", 8e6), _engine(50000, 2, "parallel", 12e6),
            _engine(50000, 2, "persistent", 6e6), _engine(300, 1, "serial", 1e6, scene="loose")]
    text = bench_table.tables(bench_table.read_rows([_write(tmp_path / "r.jsonl", rows)]))
    dense = text.split("engine, loose")[0].splitlines()
    header = next(line for line in dense if line.startswith("| N"))
    assert header.split(" | ")[2:7] == ["serial, 1", "persistent, 1", "serial, 2",
                                        "persistent, 2", "parallel, 2"]
    row = next(line for line in dense if line.startswith("| 1,000 "))
    assert "| 2.50 | 10.00 M | 8.00 M | 9.00 M | 15.00 M | 3.00 M |" in row
    assert row.endswith("| serial (1.00) | persistent (1.50) |")
    row = next(line for line in dense if line.startswith("| 50,000 "))
    assert row.endswith("| serial (1.00) | parallel (1.50) |") and "|  |" in row  # unmeasured
    assert "engine, loose scene" in text and "| 300 | 2.50 | 1.00 M |" in text


def test_engine_tables_per_arch_and_precision(tmp_path):
    """f64 and f32 rows of one N and kernel (bench --precision f64 f32), and GPU rows, each get
    their own table: none overwrites another."""
    rows = [_engine(9000, 1, "serial", 24e6), {**_engine(9000, 1, "serial", 27e6), "precision": "f32"},
            {**_engine(9000, 1, "parallel", 300e6), "arch": "cuda", "precision": "f64"},
            {**_engine(9000, 1, "parallel", 500e6), "arch": "cuda", "precision": "f32"},
            {**_engine(9000, 1, "parallel", 200e6), "arch": "cuda", "precision": "f64",
             "sums": "serial"}]  # bench --sums serial: not the GPU's default
    text = bench_table.tables(bench_table.read_rows([_write(tmp_path / "r.jsonl", rows)]), "engine")
    blocks = text.split("engine, ")[1:]
    assert [b.splitlines()[0].split(" (")[0] for b in blocks] == [
        "dense scene", "dense scene, cpu, f32", "dense scene, cuda, f64",
        "dense scene, cuda, f64, parallel kernel's sums serial", "dense scene, cuda, f32"]
    assert "| 9,000 | 2.50 | 24.00 M | serial (1.00) |" in blocks[0]
    assert "| 9,000 | 2.50 | 27.00 M | serial (1.00) |" in blocks[1]
    assert "| 9,000 | 2.50 | 300.00 M | parallel |" in blocks[2]  # no serial kernel to compare
    assert "| 9,000 | 2.50 | 200.00 M | parallel |" in blocks[3]
    assert "| 9,000 | 2.50 | 500.00 M | parallel |" in blocks[4]


def test_estimate_table_and_errors(tmp_path):
    est = {"what": "estimate", "n": 9000, "threads": 2, "kernel": "persistent",
           "pairs_per_disc": 0.93, "us_per_step_measured": 810.0, "us_per_step_model": 600.0,
           "ratio_to_model": 1.35, "ratio_to_estimate": 1.31, "start_up_s": 4.2}
    text = bench_table.tables(bench_table.read_rows([_write(tmp_path / "e.jsonl", [est])]))
    assert "| 9,000 | persistent, 2 | 0.93 | 810.0 | 600.0 | 1.35 | 1.31 | 4.2 |" in text
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"what": "engine"\n')
    with pytest.raises(ValueError, match=r"bad.jsonl:1: not a JSON row"):
        bench_table.read_rows([bad])
    empty = _write(tmp_path / "empty.jsonl", [{"what": "cells"}])
    assert bench_table.main([str(empty)]) == 2
    assert bench_table.main([str(tmp_path / "e.jsonl")]) == 0


def _lammps(ranks, rate, diff=3e-7, p=(1.0e-3, 1.0e-3 * (1 + 2e-8))):
    return {"what": "lammps", "n": 9000, "ranks": ranks, "particle_steps_per_s": rate,
            "force_diff_max": diff, "pressure_lammps": p[0], "pressure_taichi_dem": p[1]}


def test_lammps_table_one_line_per_invocation(tmp_path):
    def run(commit, scale):
        rows = [_engine(9000, 1, "serial", 24e6 * scale), _engine(9000, 1, "persistent", 20e6 * scale),
                _engine(9000, 2, "serial", 23e6 * scale), _engine(9000, 2, "persistent", 33e6 * scale),
                _lammps(1, 6e6), _lammps(2, 12e6, diff=4e-7)]
        for r in rows:
            r["commit"], r["machine"] = commit, "AMD EPYC, 2 CPUs"
        return rows
    one = _write(tmp_path / "a.jsonl", run("abc1234", 1.0) + run("def5678", 0.5))
    two = _write(tmp_path / "b.jsonl", run("0123abc", 1.0)[:-1])  # no 2-rank LAMMPS row
    text = bench_table.tables(bench_table.read_rows([one, two]), "lammps")
    lines = [line for line in text.splitlines() if line.startswith("| a.jsonl") or line.startswith("| b.jsonl")]
    assert len(lines) == 3  # two invocations in a.jsonl (engine rows after LAMMPS rows), one in b
    assert lines[0] == ("| a.jsonl, abc1234 | AMD EPYC, 2 CPUs | 9,000 | 24.00 M (serial) | 6.00 M | 4.0 "
                        "| 33.00 M (persistent) | 12.00 M | 2.8 | 1.38 | 4.0e-07 | 2.0e-08 |")
    assert "| 12.00 M (serial) | 6.00 M | 2.0 | 16.50 M (persistent) | 12.00 M | 1.4 |" in lines[1]
    assert "| 33.00 M (persistent) |  |  | 1.38 | 3.0e-07 |" in lines[2]  # unmeasured: empty cells
    summary = text[text.index("over the invocations above"):]
    assert ("| AMD EPYC, 2 CPUs | 3 | 2.0–4.0 (median 4.0) | 1.4–2.8 (median 2.1) "
            "| 1.38–1.38 (median 1.38) |") in summary  # b.jsonl's invocation has no 2-rank ratio
    b_only = bench_table.tables(bench_table.read_rows([two]), "lammps")
    assert b_only.endswith("| AMD EPYC, 2 CPUs | 1 | 4.0 |\n")  # one value: no range; LAMMPS
    # ran on one rank only there, so there is no 2-rank column
    assert "engine, dense" not in text  # --table lammps: the repeated engine rows are not tabled
    assert "engine, dense" in bench_table.tables(bench_table.read_rows([one]))
    with pytest.raises(ValueError, match="table kind 'gpu'"):
        bench_table.tables([], "gpu")
    assert bench_table.main(["--table", "estimate", str(one)]) == 2  # none of that kind


def test_rows_name_the_commit_they_measured(tmp_path):
    import shutil
    import subprocess

    from taichi_dem.tools.bench import source_version

    if shutil.which("git") is None:
        pytest.skip("git not installed")
    repo = tmp_path / "repo"
    repo.mkdir()
    code = repo / "bench.py"
    code.write_text("x = 1\n")

    def git(*args):
        return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True,
                              check=True).stdout.strip()
    git("init", "-q")
    git("add", "bench.py")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "one")
    head = git("rev-parse", "--short", "HEAD")
    assert source_version(str(code)) == head
    code.write_text("x = 2\n")  # the measured code is not the commit: say so
    assert source_version(str(code)) == head + "+dirty"
    other = repo / "copy.py"  # an untracked file (e.g. an installed copy): no commit to name
    other.write_text("x = 1\n")
    assert source_version(str(other)) is None
    assert source_version(str(tmp_path / "elsewhere" / "bench.py")) is None  # no checkout


def test_phases_table(tmp_path):
    from taichi_dem.engine.phase_clock import PHASES

    def row(threads, member, pairs):
        r = {"what": "phases", "n": 9000, "threads": threads, "member": member,
             "us_per_step_team": 300.0, "us_per_step_wall": 330.0}
        return {**r, **{p + "_us": 1.0 for p in PHASES}, "pairs_us": pairs}
    old = [row(2, 1, 199.6), row(2, 0, 189.3), row(1, 0, 234.3)]  # rows from before the split
    new = [{**row(2, 0, 180.0), "balance": "adaptive", "split": [0.56, 0.5, 0.543]}]
    path = _write(tmp_path / "p.jsonl", old + new)
    text = bench_table.tables(bench_table.read_rows([path]), "phases")
    lines = [line for line in text.splitlines() if line.startswith("| dense | 9,000")]
    assert [line.split(" | ")[2:5] for line in lines] == [
        ["1", "equal", "0"], ["2", "adaptive", "0"], ["2", "equal", "0"], ["2", "equal", "1"]]
    assert lines[0] == ("| dense | 9,000 | 1 | equal | 0 | 1.0 | 1.0 | 234.3 | 1.0 | 1.0 | 1.0 | "
                        "1.0 | 1.0 | 300.0 | 330.0 |  |")
    assert lines[1].endswith("| 0.560 / 0.500 / 0.543 |")


def test_profile_table(tmp_path):
    def row(kernel, task, us, launches):
        return {"what": "profile", "arch": "cpu", "precision": "f64", "n": 9000, "threads": 2,
                "kernel": kernel, "task": task, "us_per_step": us, "launches_per_step": launches,
                "share": None}
    rows = [row("parallel", "_step_parallel_c128_3_kernel_3_range_for", 96.0, 1.0),
            row("parallel", "_step_parallel_c128_3_kernel_0_serial", 2.0, 1.0),
            row("parallel", "half_list_c92_11_kernel_1_range_for", 3.5, 0.5),
            row("parallel", "bin_c90_11_kernel_0_serial", 0.5, 0.5),
            {**row("parallel", "(wall)", 250.0, None), "tasks_us_per_step": 102.0},
            row("serial", "_advance_serial_c124_4_kernel_0_serial", 64.0, 0.01),
            {**row("serial", "(wall)", 66.0, None), "tasks_us_per_step": 64.0}]
    loose = [{**r, "scene": "loose"} for r in rows[-2:]]  # the same N and kernel, another scene
    loose[0]["us_per_step"], loose[1]["us_per_step"] = 80.0, 90.0
    blocks = [{**r, "sums": "blocks"} for r in rows[:2] + rows[4:5]]  # and other sums
    path = _write(tmp_path / "profile.jsonl", rows + loose + blocks)
    text = bench_table.tables(bench_table.read_rows([path]), "profile")
    lines = [line for line in text.splitlines() if "| cpu |" in line]
    assert lines == [  # scenes and sums apart (rows without them: dense, serial sums), kernels
        # in ORDER (serial first), tasks costliest first
        "| dense | cpu | f64 | 9,000 | 2 | serial | serial | 66.0 | 64.0 | 0.97 | 0.01 | "
        "_advance_serial #0 serial 64.0 |",
        "| dense | cpu | f64 | 9,000 | 2 | parallel | blocks | 250.0 | 102.0 | 0.41 | 2.00 | "
        "_step_parallel #3 range_for 96.0; _step_parallel #0 serial 2.0 |",
        "| dense | cpu | f64 | 9,000 | 2 | parallel | serial | 250.0 | 102.0 | 0.41 | 3.00 | "
        "_step_parallel #3 range_for 96.0; half_list #1 range_for 3.5; _step_parallel #0 serial 2.0 |",
        "| loose | cpu | f64 | 9,000 | 2 | serial | serial | 90.0 | 64.0 | 0.71 | 0.01 | "
        "_advance_serial #0 serial 80.0 |"]
    assert bench_table.task_label("snode_reader_70_kernel_0_serial") == "snode_reader_70_kernel_0_serial"


def test_runs_table_from_load_step_rows(tmp_path):
    def run(name, walls, steps=(100, 50)):
        rows = [{"index": k, "steps": s, "wall_s": w, "e": 1.0}
                for k, (s, w) in enumerate(zip(steps, walls))]
        return _write(tmp_path / name, rows, banner=False)
    a = run("serial-1.jsonl", [30.0, 12.0])
    b = run("persistent-2.jsonl", [20.0, 8.0])
    text = bench_table.tables(bench_table.read_rows([a, b]), "runs")
    lines = [line for line in text.splitlines() if line.startswith("| ")]
    assert lines[0] == ("| load step | steps | same steps | wall (s), serial-1 | "
                        "wall (s), persistent-2 | serial-1 / persistent-2 |")
    assert lines[1:] == ["| 1 | 100 | yes | 30.0 | 20.0 | 1.50 |",
                         "| 2 | 50 | yes | 12.0 | 8.0 | 1.50 |",
                         "| all | 150 | yes | 42.0 | 28.0 | 1.50 |"]
    c = run("other.jsonl", [20.0, 8.0], steps=(100, 51))
    assert "| 2 | 50 | no |" in bench_table.tables(bench_table.read_rows([a, c]), "runs")
    d = run("short.jsonl", [20.0])
    with pytest.raises(ValueError, match="different numbers of load steps"):
        bench_table.runs_table(bench_table.read_rows([a, d]))
    # engine rows alone have no load steps
    e = _write(tmp_path / "e.jsonl", [_engine(1000, 1, "serial", 1e6)])
    with pytest.raises(ValueError, match="no runs rows"):
        bench_table.tables(bench_table.read_rows([e]), "runs")
