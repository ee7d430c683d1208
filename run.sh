#!/usr/bin/env bash
# kpam2's two entry points. Each one sets itself up on a fresh machine: it finds Python 3.12, makes
# .venv beside this script and installs the pinned dependencies (once; again when pyproject.toml changes).
#   ./run.sh demo    record a small batch of trials with the kpam2 and open-loop agents, print the table
#   ./run.sh test    run the whole test suite
set -euo pipefail
cd "$(dirname "$0")"
export HF_HUB_OFFLINE=1 PYTHONUNBUFFERED=1

find_python() {
  local c
  for c in "${KPAM2_PYTHON:-}" python3.12 "$HOME"/.pyenv/versions/3.12.*/bin/python /usr/bin/python3.12 /usr/local/bin/python3.12; do
    [ -n "$c" ] || continue
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' 2>/dev/null; then
      command -v "$c"; return 0
    fi
  done
  return 1
}

setup() {
  local stamp=.venv/.kpam2-installed
  if [ -f "$stamp" ] && [ "$stamp" -nt pyproject.toml ] && .venv/bin/python -c 'import kpam2_data' 2>/dev/null; then
    return 0
  fi
  local py
  if ! py=$(find_python); then
    echo "kpam2: Python 3.12 not found: install it (e.g. 'pyenv install 3.12') or set KPAM2_PYTHON=/path/to/python3.12" >&2
    exit 2
  fi
  echo "kpam2: setting up .venv with $py (first run takes a few minutes)" >&2
  [ -x .venv/bin/python ] || "$py" -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e ".[test]"
  touch "$stamp"
}

cmd=${1:-}
shift || true
case "$cmd" in
  demo)
    setup
    out=${KPAM2_DEMO_OUT:-runs/demo}
    for category in printed lego usb; do
      extra=()
      [ "$category" = usb ] && extra=(--two-step)
      for agent in kpam2 open_loop; do
        .venv/bin/kpam2-record --task peg_hole --category "$category" --agent "$agent" --trials "${KPAM2_DEMO_TRIALS:-3}" \
          --seed 0 --workers 2 --out "$out" --quiet --no-table "${extra[@]}" "$@"
      done
    done
    echo
    .venv/bin/python -c "from recorders.cli import summarize; from pathlib import Path; print(summarize(Path('$out')))"
    ;;
  test)
    setup
    .venv/bin/python -m pytest "$@"
    ;;
  *)
    echo "usage: ./run.sh demo | test [pytest args]" >&2
    exit 2
    ;;
esac
