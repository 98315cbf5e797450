#!/usr/bin/env bash
# The insertion_v1 pixel runs of issue #20, in two lanes that share 2 CPU cores (one run each).
# One configuration and one budget for every method, fixed before any of their cards was drawn
# (docs/design-notes.md, "Session 13"): the `cpu` preset with lr 1e-3, 851,968 env steps, the last
# checkpoint carded. Every run is started with --resume, so rerunning a lane after a stop (or in a
# new session) goes on where each run stands; a finished run returns at once. A run that stops
# non-zero (SIGTERM: `kill PID` of its m3l-eval process, Ctrl-C, an error) stops its lane.
#
#   tools/insertion_v1_runs.sh A    # m3l 8 9, vision-mae 0, touch-mae 0, qi2023 1, m3l 10
#   tools/insertion_v1_runs.sh B    # e2e 4 5, qi2023 0, vision-mae 1, touch-mae 1, e2e 6
#   tools/insertion_v1_runs.sh list # every run's command, one per line
set -euo pipefail
cd "$(dirname "$0")/.."

STEPS=851968
# The same runs in either order; since session 16 each baseline's first seed comes before the third
# m3l and e2e seeds, so Fig. 11 and claim (e) get their curves sooner (claim (a) has two seeds a side).
LANE_A=("m3l 8" "m3l 9" "vision-mae 0" "touch-mae 0" "qi2023 1" "m3l 10")
LANE_B=("e2e 4" "e2e 5" "qi2023 0" "vision-mae 1" "touch-mae 1" "e2e 6")

command_for() {  # method seed
  echo "m3l-eval train --task insertion_v1 --method $1 --seed $2 --preset cpu --set lr=1e-3 --steps $STEPS" \
       "--out training/insertion_v1-$1-s$2.safetensors --resume"
}

case "${1:-}" in
  A) runs=("${LANE_A[@]}") ;;
  B) runs=("${LANE_B[@]}") ;;
  list) for r in "${LANE_A[@]}" "${LANE_B[@]}"; do command_for $r; done; exit 0 ;;
  *) echo "usage: $0 A|B|list" >&2; exit 2 ;;
esac

export MUJOCO_GL="${MUJOCO_GL:-egl}"
for r in "${runs[@]}"; do
  echo "== $(date -u +%FT%TZ) $(command_for $r)"
  $(command_for $r)
done
