#!/usr/bin/env bash
# Both friction cases side by side (one CPU thread each), then one report comparing them.
set -euo pipefail
cd "$(dirname "$0")/.."
runs/run_mu05.sh --quiet "$@" & a=$!
runs/run_mu10.sh --quiet "$@" & b=$!
wait $a; wait $b
taichi-dem report out/mu05/run.h5 out/mu10/run.h5 --out out/report_both.html
python viz/make_figures.py out/mu05/run.h5 out/mu10/run.h5 --out out/figures_both
echo "wrote out/report_both.html and out/figures_both/"
