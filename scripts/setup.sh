#!/usr/bin/env bash
# One-step set-up: system packages (when root with apt), a virtual environment in .venv,
# and the package with its test extras. Idempotent: re-running only does what changed.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
# libopenblas0-pthread: Debian's default BLAS is the netlib reference one, and CHOLMOD's
# supernodal factorisation runs ~9x slower on it (192k-DOF 3D elasticity: 170 s vs 18 s
# here); installing OpenBLAS switches libblas.so.3 / liblapack.so.3 through alternatives.
APT_PACKAGES="libsuitesparse-dev libopenblas0-pthread calculix-ccx invesalius-examples"

if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  missing=""
  for p in $APT_PACKAGES; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
  if [ -n "$missing" ]; then
    echo "setup: installing system packages:$missing"
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing) \
      >/tmp/slicefem-apt.log 2>&1 || echo "setup: warning: apt-get failed (see /tmp/slicefem-apt.log); CHOLMOD, CalculiX and the skull CT tests will be skipped"
  fi
fi

[ -x .venv/bin/python ] || "$PY" -m venv .venv
stamp=.venv/.slicefem-stamp
want=$(sha1sum pyproject.toml | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ] || ! .venv/bin/python -c "import slicefem" 2>/dev/null; then
  echo "setup: installing slicefem and its dependencies into .venv"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e ".[test,bench]"
  # CHOLMOD is optional: it builds against the SuiteSparse headers when they are present.
  .venv/bin/python -m pip install -q -e ".[cholmod]" >/tmp/slicefem-cholmod.log 2>&1 \
    || echo "setup: note: scikit-sparse (CHOLMOD) did not build; the AMG solver is used instead"
  echo "$want" > "$stamp"
fi

# Compile the numba kernels now (cached on disk) rather than inside the first demo run.
.venv/bin/python -m slicefem._warmup || echo "setup: warning: numba warm-up failed; kernels compile on first use"
