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
    # The whole pipeline on a small default: record kpam2 trials on training instances (peg-hole, wiping,
    # place), export the successful ones to one LeRobot dataset per task, train ACT on each, evaluate the
    # learned agents beside kpam2, open-loop and the 6-DoF-pose baseline on held-out instances, write the report.
    out=${KPAM2_DEMO_OUT:-runs/demo}
    n_train=${KPAM2_DEMO_TRAIN_TRIALS:-12}
    n_eval=${KPAM2_DEMO_EVAL_TRIALS:-6}
    steps=${KPAM2_DEMO_STEPS:-1500}
    small_steps=${KPAM2_DEMO_SMALL_STEPS:-500}  # wiping and place: a servo and a press, learned faster
    rec() { .venv/bin/kpam2-record --workers 2 --quiet --no-table "$@"; }
    model() { echo "lerobot:$out/act_$1/checkpoints/last/pretrained_model"; }
    echo "== 1/5 record: kpam2 on training instances, $n_train trials per peg category, wiping and place"
    for category in printed lego usb; do
      extra=(); [ "$category" = usb ] && extra=(--two-step)
      rec --task peg_hole --category "$category" --agent kpam2 --split train --trials "$n_train" --seed 100 --out "$out/train" "${extra[@]}"
    done
    rec --task wiping --category erasers --agent kpam2 --split train --trials "$n_train" --seed 100 --out "$out/train"
    rec --task place --category mugs --agent kpam2 --split train --trials "$n_train" --seed 100 --out "$out/train"
    echo "== 2/5 export: successful trials -> one LeRobot dataset per task"
    rm -rf "$out"/dataset* "$out"/act* "$out/eval" "$out/report"  # new models: nothing evaluated before counts
    # Features beside each tick's keypoints and wrench (kpam2_data.imitation_features): the clock, for the
    # wiping strokes (a sine of time); for peg-hole also the wrench and motion 0.1-2 s back (how long a press
    # has lasted).
    features() { case "$1" in peg_hole) echo "--history 0.1,0.3,0.8,2.0 --elapsed" ;; wiping) echo "--elapsed" ;; esac; }
    for task in peg_hole wiping place; do
      # shellcheck disable=SC2046
      .venv/bin/kpam2-export "$out/train" --task "$task" --out "$out/dataset_$task" --repo-id "local/kpam2_demo_$task" \
        --fps 50 --agent kpam2 --split train --quiet $(features "$task")
    done
    echo "== 3/5 train: LeRobot ACT, $steps steps (peg-hole), $small_steps steps (wiping, place)"
    .venv/bin/kpam2-train "$out/dataset_peg_hole" --policy act --steps "$steps" --out "$out/act_peg_hole"
    for task in wiping place; do
      .venv/bin/kpam2-train "$out/dataset_$task" --policy act --steps "$small_steps" --out "$out/act_$task"
    done
    echo "== 4/5 evaluate on held-out instances, $n_eval trials per category: learned, kpam2, open-loop, pose_icp (peg-hole, place), kpam2 on usb with one look and on printed pegs at 0-15 mm"
    for category in printed lego usb; do
      extra=(); [ "$category" = usb ] && extra=(--two-step)
      for agent in "$(model peg_hole)" kpam2 open_loop pose_icp; do
        rec --task peg_hole --category "$category" --agent "$agent" --split heldout --trials "$n_eval" --seed 1000 --out "$out/eval" "${extra[@]}"
      done
    done
    # kpam2 on usb with one look (5 mm) beside its two-step rows: the paper's reason for the second look
    rec --task peg_hole --category usb --agent kpam2 --split heldout --trials "$n_eval" --seed 1000 --out "$out/eval"
    # kpam2 on printed pegs at 0-15 mm of detection error, one trial each: the paper's Fig. 5b (the report's sweep)
    rec --task peg_hole --category printed --agent kpam2 --split heldout --trials "$n_eval" --seed 1001 \
      --perception-error 0,3,6,9,12,15 --out "$out/eval"
    for agent in "$(model wiping)" kpam2 open_loop; do
      rec --task wiping --category erasers --agent "$agent" --split heldout --trials "$n_eval" --seed 1000 --out "$out/eval"
    done
    for agent in "$(model place)" kpam2 open_loop pose_icp; do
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
