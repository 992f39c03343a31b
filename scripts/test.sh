#!/usr/bin/env bash
# Install everything, then run the whole test suite (real LIGGGHTS, statsmodels, OpenCV, Dask on loopback).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
# one pytest worker per core (many tests keep only one core busy); tests sharing a module fixture that runs the
# solver are grouped onto one worker (xdist_group), so it runs once. Add -n 0 for a serial run.
python3 -m pytest -q -p no:cacheprovider -n auto --dist loadgroup --durations=15 "$@"
