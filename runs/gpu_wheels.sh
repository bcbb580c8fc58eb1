#!/usr/bin/env bash
# Wheels for runs/gpu_check.sh on a GPU machine without network whose python3 (3.12) lacks
# Taichi: this checkout's Taichi version and dill (Taichi's one dependency such an image may
# lack), for CPython 3.12 on x86-64 Linux, into .whl/ (git ignores it through .git/info/exclude).
# usage: bash runs/gpu_wheels.sh   (here, with pip and the package index; ~57 MB)
set -euo pipefail
cd "$(dirname "$0")/.."
py=${PYTHON:-python3}
version=$($py -c "import importlib.metadata as m; print(m.version('taichi'))" 2>/dev/null \
          || .venv/bin/python -c "import importlib.metadata as m; print(m.version('taichi'))")
grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo '/.whl/' >> .git/info/exclude
mkdir -p .whl
$py -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
    -d .whl "taichi==$version" "dill>=0.3"
ls -l .whl
