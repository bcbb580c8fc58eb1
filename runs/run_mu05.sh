#!/usr/bin/env bash
# The paper's oedometer run for mu = 0.5 (N = 9000): run file, frames, cells, figures, report.
# Extra arguments go to 'taichi-dem run' (e.g. --resume, --overwrite, --quiet).
set -euo pipefail
cd "$(dirname "$0")/.."
taichi-dem run runs/mu05.toml --out out/mu05 "$@"
