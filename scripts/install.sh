#!/usr/bin/env bash
# Install cotton-calib and its solvers: Debian's LIGGGHTS (+ MPI launcher) for multisphere stems, the same
# LIGGGHTS built from Debian's source with superquadrics for flat-ended stems (once, ~10 min on 2 cores; cached
# afterwards, see scripts/build-superquadric.sh), and the Python package, editable (edits take effect at once)
# with the test and Dask extras (the tests run a real Dask cluster). A user's non-editable install
# (pip install .) carries templates/, cases/ and solver/ inside the package.
set -euo pipefail
cd "$(dirname "$0")/.."
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
if ! command -v liggghts >/dev/null 2>&1 || ! command -v mpirun >/dev/null 2>&1; then
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq liggghts openmpi-bin >/dev/null
fi
bash scripts/build-superquadric.sh | tail -n 1
python3 -m pip install -q -e ".[test]"
