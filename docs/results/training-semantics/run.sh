#!/usr/bin/env bash
# Issue 15's rerun of the lambda comparison under the training semantics of that issue (time
# limits bootstrap, staggered episodes, events remove the agent, penalty once per event):
# lambda 0 and 0.075 x self-play episodes of 90 and 150 steps, seed 0, 20M steps, preset cpu,
# on the first 100 training scenes of 120 generated ones; then closed-loop evaluation of each
# final checkpoint in self-play (91 and 150 steps), human-replay and IDM.
# Usage: bash docs/results/training-semantics/run.sh ROOT   (about 9 h of one core per run on a
# 2-core machine; two lanes run at once). Every step is skipped, or resumed from its checkpoint,
# when its output exists, so rerunning it continues. tables.py ROOT prints the tables.
set -uo pipefail
[ $# -eq 1 ] || { echo "error: give one output directory (usage: run.sh ROOT)" >&2; exit 1; }
ROOT=$1
S=${SPICED:-spiced}
export NUMBA_NUM_THREADS=1
mkdir -p "$ROOT" 2> /dev/null && [ -w "$ROOT" ] || { echo "error: $ROOT: cannot write there" >&2; exit 1; }
[ -d "$ROOT/gen120" ] || $S data generate "$ROOT/gen120" --n 120 --seed 0 || exit 1
# The 30-minute anchor: SDC driving of 200 training scenes of another generated store (seed 7).
[ -d "$ROOT/anchor-src" ] || $S data generate "$ROOT/anchor-src" --n 260 --seed 7 || exit 1
[ -d "$ROOT/demos30" ] || $S demos extract "$ROOT/anchor-src" "$ROOT/demos30" --minutes 30 || exit 1
[ -f "$ROOT/anchor30.pt" ] || $S train bc "$ROOT/demos30" --out "$ROOT/anchor30.pt" --seed 0 || exit 1

train() {  # run_dir episode_steps kl_coef
  local out=$1 ep=$2 kl=$3 extra=()
  [ "$kl" != 0 ] && extra=(--anchor "$ROOT/anchor30.pt" --kl-sample 0.25)
  python3 -c "import json, sys; s = json.load(open('$out/summary.json'))
sys.exit(s['global_step'] < s['requested_steps'])" 2> /dev/null && return 0
  $S train rl "$ROOT/gen120" --out "$out" --limit 100 --steps 20000000 --seed 0 \
     --episode-steps "$ep" --kl-coef "$kl" "${extra[@]}" --threads 1 --checkpoint-every 25 \
     --resume >> "$out.log" 2>&1
}
# 100 training scenes x 2 rollouts; the KL to the 30-minute anchor is measured for every policy.
evaluate() {  # run_dir
  local run=$1 case mode ep f
  for case in self-play:150 self-play:91 human-replay:91 idm:91; do
    mode=${case%:*} ep=${case#*:} f=$run/eval-${case/:/-}.json
    [ -s "$f" ] && continue
    $S eval "$run/latest.pt" "$ROOT/gen120" --mode "$mode" --split train --limit 100 \
       --rollouts 2 --episode-steps "$ep" --anchor "$ROOT/anchor30.pt" --json > "$f.tmp" \
       && mv "$f.tmp" "$f"
  done
}
lane() {  # episode_steps
  train "$ROOT/l0-ep$1-s0" "$1" 0 && evaluate "$ROOT/l0-ep$1-s0" \
    && train "$ROOT/l0.075-ep$1-s0" "$1" 0.075 && evaluate "$ROOT/l0.075-ep$1-s0"
}
lane 150 & lane 90 & wait
