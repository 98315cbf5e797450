#!/usr/bin/env bash
# The #20 sweeps of every carded insertion_v1 pixel policy into the paper store (docs/design-notes.md,
# "Session 15": fixed before any of them ran). Sampled actions; each protocol's own episodes and seeds.
# Rerun after each new card: the store keeps every episode already run, so only the new ones run.
#
#   tools/insertion_v1_sweeps.sh [WORKERS]   # default 1 (two training lanes share the 2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
WORKERS="${1:-1}"
STORE=reports/paper/store.sqlite
export MUJOCO_GL="${MUJOCO_GL:-egl}"
shopt -s nullglob

carded() {  # the policies/ checkpoints of these methods that have a model card
  for m in "$@"; do
    for f in policies/insertion_v1-"$m"-s*.safetensors; do
      if [[ -f "$f" && -f "${f%.safetensors}.md" ]]; then echo "$f"; fi
    done
  done
}

policy_args() { for f in "$@"; do printf -- '--policy %s ' "$f"; done; }

noise=$(carded m3l e2e)
every=$(carded m3l e2e vision-mae qi2023 touch-mae)
[[ -n "$every" ]] || { echo "no carded insertion_v1 policies in policies/" >&2; exit 2; }
echo "== $(date -u +%FT%TZ) noise on:" $noise
m3l-eval noise --task insertion_v1 $(policy_args $noise) --stochastic --store "$STORE" --workers "$WORKERS" --quiet
echo "== $(date -u +%FT%TZ) constant vision and unseen pegs on:" $every
m3l-eval constant-vision --task insertion_v1 $(policy_args $every) --stochastic --store "$STORE" --workers "$WORKERS" --quiet
m3l-eval unseen-pegs $(policy_args $every) --stochastic --store "$STORE" --workers "$WORKERS" --quiet
echo "== $(date -u +%FT%TZ) done"
