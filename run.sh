#!/usr/bin/env bash
# kpam2's two entry points. Each one sets itself up on a fresh machine: it finds Python 3.12, makes
# .venv beside this script and installs the pinned dependencies (once; again when pyproject.toml changes).
#   ./run.sh demo    the main job on a small default: record, export, train, evaluate, report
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
    # The whole pipeline on a small default: record kpam2 peg-hole trials on training instances, export
    # the successful ones to a LeRobot dataset, train ACT briefly, evaluate it beside kpam2, open-loop and the
    # 6-DoF-pose baseline on held-out instances, add a small wiping batch (kpam2 and open-loop, held-out
    # erasers) and a mug place batch (kpam2, open-loop, pose_icp, held-out mugs), write the report.
    out=${KPAM2_DEMO_OUT:-runs/demo}
    n_train=${KPAM2_DEMO_TRAIN_TRIALS:-12}
    n_eval=${KPAM2_DEMO_EVAL_TRIALS:-6}
    steps=${KPAM2_DEMO_STEPS:-1500}
    rec() { .venv/bin/kpam2-record --workers 2 --quiet --no-table "$@"; }
    echo "== 1/5 record: kpam2 on training instances, $n_train trials per category"
    for category in printed lego usb; do
      extra=(); [ "$category" = usb ] && extra=(--two-step)
      rec --task peg_hole --category "$category" --agent kpam2 --split train --trials "$n_train" --seed 100 --out "$out/train" "${extra[@]}"
    done
    echo "== 2/5 export: successful trials -> LeRobot dataset"
    rm -rf "$out/dataset" "$out/act" "$out/eval" "$out/report"  # a new model: nothing evaluated before counts
    .venv/bin/kpam2-export "$out/train" --out "$out/dataset" --repo-id local/kpam2_demo --fps 50 --agent kpam2 --split train --quiet
    echo "== 3/5 train: LeRobot ACT, $steps steps"
    .venv/bin/kpam2-train "$out/dataset" --policy act --steps "$steps" --out "$out/act"
    echo "== 4/5 evaluate on held-out instances: learned, kpam2, open-loop, pose_icp, $n_eval trials per category; wiping: kpam2, open-loop; place: kpam2, open-loop, pose_icp"
    for category in printed lego usb; do
      extra=(); [ "$category" = usb ] && extra=(--two-step)
      for agent in "lerobot:$out/act/checkpoints/last/pretrained_model" kpam2 open_loop pose_icp; do
        rec --task peg_hole --category "$category" --agent "$agent" --split heldout --trials "$n_eval" --seed 1000 --out "$out/eval" "${extra[@]}"
      done
    done
    for agent in kpam2 open_loop; do
      rec --task wiping --category erasers --agent "$agent" --split heldout --trials "$n_eval" --seed 1000 --out "$out/eval"
    done
    for agent in kpam2 open_loop pose_icp; do
      rec --task place --category mugs --agent "$agent" --split heldout --trials "$n_eval" --seed 1000 --out "$out/eval"
    done
    echo "== 5/5 report"
    .venv/bin/kpam2-report "$out/eval" --out "$out/report"
    case "$out" in /*) report="$out/report/index.html" ;; *) report="$(pwd)/$out/report/index.html" ;; esac
    echo "report: $report"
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
