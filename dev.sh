#!/usr/bin/env bash
# One entry point for a fresh clone: makes .venv, installs, and runs.
#   ./dev.sh demo    the main job: `gcs plan` on configs/sarasota.yaml with the embedded simulators
#   ./dev.sh test    the whole test suite (what CI runs)
#   ./dev.sh bench   the benchmarks in bench/
#   ./dev.sh fuzz    the fuzz properties (tests/test_fuzz_*.py) with many more examples
#                    (FUZZ_EXAMPLES, default 2000 here; CI runs them with 30)
#   ./dev.sh lint    ruff
set -euo pipefail
cd "$(dirname "$0")"

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
VENV=.venv
STAMP=$VENV/.installed

if [ ! -x "$VENV/bin/python" ] || [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ]; then
  echo "setting up $VENV (first run installs the dependencies, about a minute)" >&2
  "$PY" -m venv "$VENV"
  log=$VENV/install.log
  if ! { "$VENV/bin/python" -m pip install -q -e '.[dev]' &&
         # MAVProxy is a test peer only; installed lean (its GUI dependencies are not needed).
         "$VENV/bin/python" -m pip install -q --no-deps 'MAVProxy>=1.8,<2'; } >"$log" 2>&1; then
    grep -v '^WARNING: Location' "$log" | tail -20 >&2
    echo "installing the dependencies failed; full log in $log" >&2
    exit 1
  fi
  touch "$STAMP"
fi

# The live map's browser tests drive Debian's chromium through Playwright (never a browser
# that `playwright install` would download).
if [ "${1:-demo}" = test ] && [ ! -x /usr/bin/chromium ] && [ "$(id -u)" = 0 ] &&
   command -v apt-get >/dev/null 2>&1; then
  echo "installing chromium for the browser tests (apt-get)" >&2
  { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium; } \
    >"$VENV/apt-chromium.log" 2>&1 ||
    echo "chromium could not be installed (see $VENV/apt-chromium.log); the browser tests skip" >&2
fi

export MAVLINK20=1
# The planner keys a sub-folder of this on a hash of its sources (planner/jit.py).
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$PWD/.numba_cache}"
export MPLBACKEND=Agg

cmd=${1:-demo}
shift || true
# Compile the planner's numba kernels once per change of them (~30 s), before anything runs.
case "$cmd" in demo|test|bench) "$VENV/bin/python" -m planner.warmup --if-cold ;; esac
case "$cmd" in
  demo)  exec "$VENV/bin/gcs" plan --scenario configs/sarasota.yaml --speedup 20 --yes "$@" ;;
  # Tests marked serial (a terminal's and an operator's timing) run after the rest, alone.
  test)  "$VENV/bin/python" -m pytest -q -n 2 -m "not serial" "$@"
         exec "$VENV/bin/python" -m pytest -q -p no:xdist -m serial "$@" ;;
  bench) for b in bench/bench_*.py; do echo "== $b"; "$VENV/bin/python" "$b" "$@"; done ;;
  fuzz)  FUZZ_EXAMPLES=${FUZZ_EXAMPLES:-2000} exec "$VENV/bin/python" -m pytest -q -n 2 \
           --timeout 3600 tests/test_fuzz_*.py "$@" ;;
  lint)  exec "$VENV/bin/ruff" check . ;;
  *)     echo "usage: ./dev.sh demo|test|bench|fuzz|lint [args]" >&2; exit 2 ;;
esac
