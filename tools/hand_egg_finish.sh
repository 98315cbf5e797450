#!/usr/bin/env bash
# What follows a finished egg pixel run of issue #24, as docs/design-notes.md ("Session 16") fixed it
# before any pixel run was seen: its last checkpoint ships (copied with its curve into policies/), its
# model card is drawn (100 in-domain episodes, mean action), and the camera-pose protocol
# (protocols/camera_pose.toml: the training view and 8 held-out poses, 50 episodes each, mean action)
# is swept on it into the paper store. `tools/hand_egg_runs.sh` calls this after each run it finishes.
#
# Rerunnable: a run not yet at its budget is left alone; one already carded is not carded again; the
# store keeps every episode already run, so a sweep cut short goes on where it stopped. What is left to
# a person: `m3l-eval figures ...` (Fig. 15's egg half and claim (d)), the design notes and the commit.
#
#   tools/hand_egg_finish.sh training/hand_egg-m3l-vision-s0.safetensors [...]
set -euo pipefail
cd "$(dirname "$0")/.."

POLICIES="${M3L_EGG_POLICIES_DIR:-policies}"  # where finished runs ship (a test points it elsewhere)
STORE="${M3L_EGG_STORE:-reports/paper/store.sqlite}"
export MUJOCO_GL="${MUJOCO_GL:-egl}"

(( $# )) || { echo "usage: $0 training/hand_egg-METHOD-sSEED.safetensors ..." >&2; exit 2; }
for run in "$@"; do
  if ! tools/run_has_finished.py "$run"; then
    echo "== $(date -u +%FT%TZ) not finished, left alone: $run"
    continue
  fi
  shipped="$POLICIES/$(basename "$run")"
  if [[ ! -f "${shipped%.safetensors}.md" ]]; then
    echo "== $(date -u +%FT%TZ) ship and card: $shipped"
    mkdir -p "$POLICIES"
    cp "$run" "$shipped"
    cp "${run%.safetensors}.curve.csv" "${shipped%.safetensors}.curve.csv"
    m3l-eval card "$shipped"
  fi
  echo "== $(date -u +%FT%TZ) camera-pose sweep: $shipped"
  m3l-eval camera-pose --policy "$shipped" --store "$STORE" --workers 1 --quiet
done
echo "== $(date -u +%FT%TZ) done"
