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
