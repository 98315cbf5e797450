#!/usr/bin/env bash
# The egg's pixel runs of issue #24, in lanes that share the 2 CPU cores (one run each). One
# configuration and one budget for the three methods, fixed by the rule of docs/design-notes.md
# ("Session 16") before any pixel run was seen: the `cpu` preset's model with the PPO values the egg's
# state policy learned with (rollout 32,768 over 8 envs, batch 512, 10 epochs, lr 1e-4; the paper's
# Table 1), 6,029,312 env steps (the state policy's budget), the last checkpoint carded.
#
# One queue for every lane. Claim (d) compares m3l-vision with vision-mae, so they come first and lane
# 1 and lane 2 start on them; then each lane goes down the queue, skipping a run another process is
# training (its lock, m3l_eval/train/run_lock.py), so m3l 0, then each second seed, goes to whichever
# lane frees first. Every run is started with --resume: rerunning the lanes after a stop (or in a new
# session) goes on where each run stands, and a finished run returns at once. A run that stops
# non-zero (SIGTERM: `kill PID` of its m3l-eval process, Ctrl-C, an error) stops its lane. A run that
# has run its whole budget is shipped, carded and swept on camera poses (tools/hand_egg_finish.sh)
# before its lane goes on.
#
# --stop-by WHEN (a session's end; `m3l-eval train --stop-by`) is resolved once, when the lane starts,
# and handed to each run: a run stops, saved, before an update that would end after it, and a run that
# returns short of its budget so stops its lane (the next would not fit either).
#
#   tools/hand_egg_runs.sh lane 1   # m3l-vision 0, then the rest of the queue (m3l 0, m3l-vision 1, vision-mae 1)
#   tools/hand_egg_runs.sh lane 2   # vision-mae 0, then the rest of the queue
#   tools/hand_egg_runs.sh run      # the whole queue in one lane (as lane 1)
#   tools/hand_egg_runs.sh lane 1 --stop-by 04:20   # ... each run saved and stopped before 04:20
#   tools/hand_egg_runs.sh list     # every run's command, queue order, one per line
set -euo pipefail
cd "$(dirname "$0")/.."

STEPS=6029312
# Seed 1 of claim (d)'s pair follows (the issue prefers two seeds), whatever seed 0 shows: fixed before any card.
QUEUE=("m3l-vision 0" "vision-mae 0" "m3l 0" "m3l-vision 1" "vision-mae 1")

RUNS_DIR="${M3L_EGG_RUNS_DIR:-training}"  # where the runs' files lie (a test points it elsewhere)

out_for() { echo "$RUNS_DIR/hand_egg-$1-s$2.safetensors"; }  # method seed

command_for() {  # method seed
  echo "m3l-eval train --task hand_egg --method $1 --seed $2 --preset cpu --set n_envs=8 --set rollout=32768" \
       "--set batch_size=512 --set epochs=10 --set lr=1e-4 --steps $STEPS --out $(out_for "$1" "$2") --resume${STOP_BY:+ --stop-by $STOP_BY}"
}

being_trained() {  # method seed: true while another process holds the run
  python -c 'import sys; from m3l_eval.train.run_lock import trainer_of; sys.exit(0 if trainer_of(sys.argv[1]) else 1)' \
    "$(out_for "$1" "$2")"
}

STOP_BY=""
mode="${1:-}"
case "$mode" in
  lane) first=$(( ${2:-0} - 1 )); shift $(( $# < 2 ? $# : 2 )) ;;
  run) shift ;;
esac
if [[ "$mode" == lane || "$mode" == run ]] && (( $# )) && [[ "$1" != --stop-by || $# -ne 2 ]]; then
  echo "usage: $0 lane N|run [--stop-by WHEN] (not: $*)" >&2; exit 2
fi
if [[ "${1:-}" == --stop-by ]]; then
  # Resolved now: a clock time read again by a run started after it would mean tomorrow.
  STOP_BY=$(python -c 'import sys
from m3l_eval.train.deadline import StopByError, parse_stop_by
try:
    print(parse_stop_by(sys.argv[1]).isoformat(timespec="seconds"))
except StopByError as err:
    sys.exit(f"{sys.argv[2]}: {err}")' "${2:-}" "$0") || exit 2
fi

case "$mode" in
  lane)
    if (( first < 0 || first >= ${#QUEUE[@]} )); then echo "usage: $0 lane 1|2|...|${#QUEUE[@]} [--stop-by WHEN]" >&2; exit 2; fi
    runs=("${QUEUE[@]:first}" "${QUEUE[@]:0:first}") ;;
  run) runs=("${QUEUE[@]}") ;;
  list) for r in "${QUEUE[@]}"; do command_for $r; done; exit 0 ;;
  *) echo "usage: $0 lane N|run|list [--stop-by WHEN]" >&2; exit 2 ;;
esac

export MUJOCO_GL="${MUJOCO_GL:-egl}"
for r in "${runs[@]}"; do
  if being_trained $r; then
    echo "== $(date -u +%FT%TZ) skipped, another process trains it: $(out_for $r)"
    continue
  fi
  echo "== $(date -u +%FT%TZ) $(command_for $r)"
  $(command_for $r)
  if [[ -n "$STOP_BY" ]] && ! tools/run_has_finished.py "$(out_for $r)"; then
    echo "== $(date -u +%FT%TZ) stopped short of its budget before --stop-by $STOP_BY: the lane stops"
    exit 0
  fi
  tools/hand_egg_finish.sh "$(out_for $r)"  # ship, card and sweep it once it has run its whole budget
done
