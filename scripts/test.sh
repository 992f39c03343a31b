#!/usr/bin/env bash
# Install everything, then run the whole test suite (real LIGGGHTS, statsmodels, OpenCV, Dask on loopback).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
python3 -m pytest -q -p no:cacheprovider --durations=15 "$@"
