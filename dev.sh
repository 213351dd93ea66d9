#!/usr/bin/env bash
# One entry point for a fresh clone: makes .venv, installs, and runs.
#   ./dev.sh demo    the main job: `gcs plan` on configs/sarasota.yaml with the embedded simulators
#   ./dev.sh test    the test suite (what CI runs); --all adds the extended tests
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

cmd=${1:-demo}
shift || true

# The live map's browser tests drive Debian's chromium through Playwright (never a browser
# that `playwright install` would download). apt runs in the background, beside the install,
# the numba warm-up and the tests; the browser tests wait for it (CHROMIUM_INSTALL_PID).
chromium_pid=
if [ "$cmd" = test ] && [ ! -x /usr/bin/chromium ] && [ "$(id -u)" = 0 ] &&
   command -v apt-get >/dev/null 2>&1; then
  echo "installing chromium for the browser tests (apt-get, in the background)" >&2
  mkdir -p "$VENV"
  { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium; } \
    >"$VENV/apt-chromium.log" 2>&1 &
  chromium_pid=$!
  export CHROMIUM_INSTALL_PID=$chromium_pid
fi

# uv (from PyPI) installs the same requirements several times faster than pip; pip is the
# fallback when uv cannot be had or fails.
install_deps() {
  local py=$VENV/bin/python log=$VENV/install.log uv
  uv=$(command -v uv || echo "$VENV/bin/uv")
  : >"$log"
  if { [ -x "$uv" ] || "$py" -m pip install -q 'uv>=0.4,<1'; } >>"$log" 2>&1 &&
     { "$uv" pip install -q --compile-bytecode --python "$py" -e '.[dev]' &&
       # MAVProxy is a test peer only; installed lean (its GUI dependencies are not needed).
       "$uv" pip install -q --compile-bytecode --python "$py" --no-deps 'MAVProxy>=1.8,<2'
     } >>"$log" 2>&1
  then
    return 0
  fi
  echo "uv could not install the dependencies (see $log); trying pip" >&2
  "$py" -m pip install -q -e '.[dev]' >>"$log" 2>&1 &&
    "$py" -m pip install -q --no-deps 'MAVProxy>=1.8,<2' >>"$log" 2>&1
}

if [ ! -x "$VENV/bin/python" ] || [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ]; then
  echo "setting up $VENV (the first run installs the dependencies)" >&2
  "$PY" -m venv "$VENV"
  if ! install_deps; then
    grep -v '^WARNING: Location' "$VENV/install.log" | tail -20 >&2
    echo "installing the dependencies failed; full log in $VENV/install.log" >&2
    exit 1
  fi
  touch "$STAMP"
fi

export MAVLINK20=1
# Byte-compiled modules are kept (uv compiles the dependencies at install): with
# PYTHONDONTWRITEBYTECODE set, every process the tests start (hundreds) compiled numpy, scipy,
# zenoh and the project from source again, ~2 s each.
unset PYTHONDONTWRITEBYTECODE
# numba's cache: the user's (~/.cache/hazmat-gcs/numba), the one the console scripts and
# the tests use too, unless NUMBA_CACHE_DIR says otherwise (planner/jit.py keys it).
export MPLBACKEND=Agg

# Compile the planner's numba kernels once per change of them (~40 s), before anything runs;
# the test suite does it itself (tests/conftest.py), while its workers start and collect.
case "$cmd" in demo|bench) "$VENV/bin/python" -m planner.warmup --if-cold ;; esac
chromium_done() {
  if [ -n "$chromium_pid" ] && ! wait "$chromium_pid"; then
    echo "chromium could not be installed (see $VENV/apt-chromium.log); the browser tests skip" >&2
  fi
}
case "$cmd" in
  demo)  exec "$VENV/bin/gcs" plan --scenario configs/sarasota.yaml --speedup 20 --yes "$@" ;;
  # Tests marked serial (a terminal's and an operator's timing) run after the rest, alone.
  # loadgroup: tests that read one shared sortie (tests/support/sorties.py) share a worker.
  # --all adds the tests marked extended (further sorties and load cases of paths the default
  # suite already flies: ~10 more minutes on 2 cores); CI runs the default suite.
  test)  status=0 tier="not extended"
         if [ "${1:-}" = --all ]; then tier="extended or not extended"; shift; fi
         "$VENV/bin/python" -m pytest -q -n 2 --dist loadgroup -m "($tier) and not serial" "$@" ||
           status=$?
         chromium_done
         [ "$status" = 0 ] || exit "$status"
         status=0
         "$VENV/bin/python" -m pytest -q -p no:xdist -m "($tier) and serial" "$@" || status=$?
         [ "$status" = 5 ] && status=0  # 5: this tier has no serial test
         exit "$status" ;;
  bench) for b in bench/bench_*.py; do echo "== $b"; "$VENV/bin/python" "$b" "$@"; done ;;
  fuzz)  FUZZ_EXAMPLES=${FUZZ_EXAMPLES:-2000} exec "$VENV/bin/python" -m pytest -q -n 2 \
           --timeout 3600 tests/test_fuzz_*.py "$@" ;;
  lint)  exec "$VENV/bin/ruff" check . ;;
  *)     echo "usage: ./dev.sh demo|test|bench|fuzz|lint [args]" >&2; exit 2 ;;
esac
