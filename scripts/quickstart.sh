#!/usr/bin/env bash
# One script behind the README's two Quickstart commands and .ci/run, so they cannot drift.
#   bash scripts/quickstart.sh run    install the package in .venv and run the main job
#   bash scripts/quickstart.sh test   install the package with its test and docs extras, run ruff and mypy, then the suite
#                                     on every core (SMPC_TEST_WORKERS: how many; 0: in one process)
#                                     (the documentation build with warnings as errors is one of its tests)
# Needs only python3 (>= 3.11, with venv) and gcc. Set SMPC_VENV to use another environment folder.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${SMPC_VENV:-.venv}"
PY="${PYTHON:-python3}"

ensure_venv() {
  if [ ! -x "$VENV/bin/python" ]; then
    "$PY" -m venv "$VENV"
  fi
  "$VENV/bin/python" -m pip install --quiet --upgrade pip
}

case "${1:-}" in
  run)
    ensure_venv
    "$VENV/bin/python" -m pip install --quiet -e .
    shift
    # The main job: the flagship study (stochastic vs nominal MPC on the arm, thesis 6.6), with its
    # embedded default of 20 noise realisations (a few minutes on 2 cores); outputs in outputs/chapter6.
    exec "$VENV/bin/smpc" study chapter6 "$@"
    ;;
  test)
    ensure_venv
    "$VENV/bin/python" -m pip install --quiet -e '.[test,control,qp,mc,docs]'
    # the peer study's tests run ampyc 0.0.3 itself: its two imports, without the jupyter / PyQt6 it declares
    "$VENV/bin/python" -m pip install --quiet 'casadi>=3.6,<3.9' 'polytope>=0.2.5,<0.3'
    "$VENV/bin/python" -m pip install --quiet --no-deps 'ampyc==0.0.3'
    shift
    # the linter and the type checker on the library, the plants and rt (configured in pyproject.toml)
    "$VENV/bin/python" -m ruff check smpc plants rt
    "$VENV/bin/python" -m mypy
    # on every core (pytest-xdist; SMPC_TEST_WORKERS=0 runs it in this process, e.g. to use a debugger)
    exec "$VENV/bin/python" -m pytest -n "${SMPC_TEST_WORKERS:-auto}" "$@"
    ;;
  *)
    echo "usage: bash scripts/quickstart.sh run|test [extra arguments]" >&2
    exit 2
    ;;
esac
