#!/usr/bin/env bash
# Build LIGGGHTS with superquadric particles (flat-ended stems) from Debian's own source package.
#
# Debian's liggghts binary has no superquadrics; the source package of the same version does. This script
# fetches that source through apt (adding a deb-src entry beside the machine's deb822 sources), applies two
# small fixes for g++ 12, adds cotton-calib's contact models from solver/ (the body-level rolling friction
# body_cdt), builds it with MPI and installs the binary into a cache keyed by the source version, the flags
# and those models:
#     ${COTTON_CALIB_CACHE:-~/.cache/cotton-calib}/liggghts-superquadric/<version>-<flags hash>/liggghts
# A second call finds the cached binary and does nothing. cotton-calib finds it there (or at
# $COTTON_CALIB_LIGGGHTS_SQ). Prints the binary's path on its last line.
#
# Cost: about 10 min on 2 idle cores, 10 MB binary; needs libopenmpi-dev, cmake, g++ (installed here).
# VTK dumps are left out of this build (no libvtk dev package needed): cotton-calib writes ParaView files
# for superquadric runs from Python.
set -euo pipefail
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
CACHE_ROOT="${COTTON_CALIB_CACHE:-$HOME/.cache/cotton-calib}/liggghts-superquadric"
# the source tree's own default flags, plus the two that src/MAKE/Makefile.auto adds for USE_SUPERQUADRICS
FLAGS="-O2 -funroll-loops -fstrict-aliasing -fPIC -std=c++11 -Wno-literal-suffix -DSUPERQUADRIC_ACTIVE_FLAG -DNONSPHERICAL_ACTIVE_FLAG"
JOBS="${JOBS:-$(nproc)}"

need_pkgs=()
for p in libopenmpi-dev cmake g++ make libboost-dev xz-utils; do
  dpkg -s "$p" >/dev/null 2>&1 || need_pkgs+=("$p")
done
src_list=/etc/apt/sources.list.d/cotton-calib-src.sources
if ! grep -rqs "deb-src" /etc/apt/sources.list /etc/apt/sources.list.d/ 2>/dev/null; then
  if [ -f /etc/apt/sources.list.d/debian.sources ]; then
    sed 's/^Types: deb$/Types: deb-src/' /etc/apt/sources.list.d/debian.sources | $SUDO tee "$src_list" >/dev/null
  else
    grep -h '^deb ' /etc/apt/sources.list | sed 's/^deb /deb-src /' | $SUDO tee /etc/apt/sources.list.d/cotton-calib-src.list >/dev/null
  fi
  UPDATED=0
else
  UPDATED=1
fi

version=$(dpkg-query -W -f='${Version}' liggghts 2>/dev/null || true)
[ -n "$version" ] || version=$(apt-cache policy liggghts | awk '/Candidate:/ {print $2}')
[ -n "$version" ] && [ "$version" != "(none)" ] || { echo "build-superquadric: no liggghts package known to apt" >&2; exit 1; }
here=$(cd "$(dirname "$0")/.." && pwd)
models=$(cat "$here"/solver/* 2>/dev/null | sha1sum | cut -d" " -f1)
extra=${models:0:10}
key=$(printf '%s %s %s' "$version" "$FLAGS" "$extra" | sha1sum | cut -c1-10)
dest="$CACHE_ROOT/${version//[^A-Za-z0-9.+-]/_}-$key"
if [ -x "$dest/liggghts" ]; then
  echo "superquadric LIGGGHTS already built: $dest/liggghts"
  echo "$dest/liggghts"
  exit 0
fi

if [ "${UPDATED}" = 0 ] || [ ${#need_pkgs[@]} -gt 0 ]; then
  $SUDO apt-get update -qq
fi
if [ ${#need_pkgs[@]} -gt 0 ]; then
  $SUDO apt-get install -y -qq "${need_pkgs[@]}" >/dev/null
fi

work=$(mktemp -d "${TMPDIR:-/tmp}/liggghts-sq.XXXXXX")
trap 'rm -rf "$work"' EXIT
cd "$work"
# apt-get source may stop before unpacking (the Debian patch tarball is not always on the mirror): the
# orig tarball is all this build needs.
apt-get source --download-only liggghts >/dev/null 2>&1 || true
orig=$(ls liggghts_*.orig.tar.* 2>/dev/null | head -n 1 || true)
[ -n "$orig" ] || { echo "build-superquadric: apt-get source liggghts fetched no .orig tarball (is a deb-src entry reachable?)" >&2; exit 1; }
tar xf "$orig"
top=$(find . -maxdepth 2 -name CMakeLists.txt -path '*/src/*' -printf '%h\n' | head -n 1)
[ -n "$top" ] || top=$(find . -maxdepth 3 -type d -name src | head -n 1)
srcdir=$(cd "$top" && pwd)

# g++ 12 fixes (what Debian's patches carry): a temporary ostringstream bound to a non-const reference, and
# an ordered comparison of a pointer with 0.
python3 - "$srcdir" <<'PY'
import re, sys, pathlib
src = pathlib.Path(sys.argv[1])
u = src / "utils.h"
t = u.read_text()
t2 = re.sub(r"return\s+static_cast<\s*std::ostringstream\s*&\s*>\s*\(+\s*std::ostringstream\(\)\s*<<\s*(.*?)(?:\s*\))+\s*\.str\(\)\s*;",
            r"std::ostringstream oss_; oss_ << \1; return oss_.str();", t)
if "static_cast< std::ostringstream" in t2 or "static_cast<std::ostringstream" in t2:
    sys.exit("build-superquadric: utils.h fix did not apply")
u.write_text(t2)
f = src / "finish.cpp"
t = f.read_text()
f.write_text(re.sub(r"numneigh\s*>\s*0", "numneigh != NULL", t))
PY
# cotton-calib's own contact models (solver/*.h, e.g. rolling_friction body_cdt): LIGGGHTS' Make.sh picks up
# every rolling_model_*.h in src/ when it generates its style headers
# and the whitelist of the model combinations the decks use (compiled optimised; others run ~20 % slower)
cp "$here"/solver/* "$srcdir"/ 2>/dev/null || true
# VTK dumps need libvtk dev files; cotton-calib writes ParaView files itself.
mkdir -p "$work/novtk"
for f in "$srcdir"/dump_*vtk* "$srcdir"/dump_mesh* "$srcdir"/dump_particle* "$srcdir"/dump_local_gran*; do
  [ -e "$f" ] && mv "$f" "$work/novtk/"
done

mkdir -p "$work/build"
cd "$work/build"
cmake "$srcdir" -DCMAKE_BUILD_TYPE=Release -DCMAKE_CXX_FLAGS="$FLAGS" >cmake.log 2>&1 \
  || { tail -n 30 cmake.log >&2; echo "build-superquadric: cmake failed" >&2; exit 1; }
make -j"$JOBS" liggghts_bin >make.log 2>&1 || { grep -m 20 -E "error|Error" make.log >&2; echo "build-superquadric: make failed (log: $work/build/make.log)" >&2; trap - EXIT; exit 1; }
bin=./liggghts
[ -x "$bin" ] || { echo "build-superquadric: no binary produced" >&2; exit 1; }
mkdir -p "$dest"
cp "$bin" "$dest/liggghts.tmp" && mv "$dest/liggghts.tmp" "$dest/liggghts"
printf 'version=%s\nflags=%s\nmodels=%s\n' "$version" "$FLAGS" "$models" > "$dest/BUILD_INFO"
echo "superquadric LIGGGHTS built: $dest/liggghts"
echo "$dest/liggghts"
