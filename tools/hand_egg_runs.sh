#!/usr/bin/env bash
# The egg's pixel runs of issue #24, in two lanes that share the 2 CPU cores (one run each) once the
# #20 runs are done. One configuration and one budget for the three methods, fixed by the rule of
# docs/design-notes.md ("Session 16") before any pixel run was seen: the `cpu` preset's model with the
# PPO values the egg's state policy learned with (rollout 32,768 over 8 envs, batch 512, 10 epochs,
# lr 1e-4; the paper's Table 1), 6,029,312 env steps (the state policy's budget), the last checkpoint
# carded. Claim (d) compares m3l-vision with vision-mae, so those two run side by side first; m3l
# (begun alone in session 18) follows in lane A. Every run is started with --resume, so rerunning a
# lane after a stop (or in a new session) goes on where each run stands; a finished run returns at
# once. A run that stops non-zero (SIGTERM, Ctrl-C, an error) stops its lane.
#
#   tools/hand_egg_runs.sh A       # m3l-vision 0, then m3l 0
#   tools/hand_egg_runs.sh B       # vision-mae 0
#   tools/hand_egg_runs.sh run     # all three in one lane: m3l-vision 0, vision-mae 0, m3l 0
#   tools/hand_egg_runs.sh list    # every run's command, one per line
set -euo pipefail
cd "$(dirname "$0")/.."

STEPS=6029312
LANE_A=("m3l-vision 0" "m3l 0")
LANE_B=("vision-mae 0")
ALL=("m3l-vision 0" "vision-mae 0" "m3l 0")

command_for() {  # method seed
  echo "m3l-eval train --task hand_egg --method $1 --seed $2 --preset cpu --set n_envs=8 --set rollout=32768" \
       "--set batch_size=512 --set epochs=10 --set lr=1e-4 --steps $STEPS" \
       "--out training/hand_egg-$1-s$2.safetensors --resume"
}

case "${1:-}" in
  A) runs=("${LANE_A[@]}") ;;
  B) runs=("${LANE_B[@]}") ;;
  run) runs=("${ALL[@]}") ;;
  list) for r in "${ALL[@]}"; do command_for $r; done; exit 0 ;;
  *) echo "usage: $0 A|B|run|list" >&2; exit 2 ;;
esac

export MUJOCO_GL="${MUJOCO_GL:-egl}"
for r in "${runs[@]}"; do
  echo "== $(date -u +%FT%TZ) $(command_for $r)"
  $(command_for $r)
done
