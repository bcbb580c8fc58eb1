"""The GPU check's harness, on the CPU: ``pytest --arch cuda`` (tests/conftest.py) selects the
engine test files and tests/test_gpu.py and nothing else, and ``runs/gpu_check.sh`` refuses an
unknown part before it runs anything (its parts run on a GPU machine: tests/test_gpu.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ENGINE_TESTS

ROOT = Path(__file__).resolve().parents[1]


def _collected(args, env=None) -> set[str]:
    res = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q",
                          "-p", "no:cacheprovider", *args, "tests"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300,
                         env={**os.environ, **(env or {})})
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return {line.split("::")[0] for line in res.stdout.splitlines() if "::" in line}


@pytest.mark.parametrize("how", ["option", "environment"])
def test_arch_cuda_selects_the_engine_tests_alone(how):
    args, env = (["--arch", "cuda"], None) if how == "option" else ([], {"TAICHI_DEM_TEST_ARCH": "cuda"})
    files = _collected(args, env)
    assert files == {f"tests/{m}.py" for m in ENGINE_TESTS + ("test_gpu",)}
    everything = _collected(["--arch", "cpu"], {"TAICHI_DEM_TEST_ARCH": "cuda"})  # the option wins
    assert files < everything and "tests/test_arch_option.py" in everything


def test_gpu_check_refuses_an_unknown_part(tmp_path):
    res = subprocess.run(["bash", str(ROOT / "runs" / "gpu_check.sh"), str(tmp_path / "out"),
                          "bench", "benchmark"], capture_output=True, text=True, timeout=60,
                         env={**os.environ, "PYTHON": sys.executable})
    assert res.returncode == 2
    assert "unknown part benchmark: allowed tests quick bench profile baseline" in res.stderr
    assert not (tmp_path / "out" / "bench.jsonl").exists()  # refused before the first part
