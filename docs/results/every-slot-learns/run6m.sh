#!/bin/bash
# Issue 25's "done when": a 6M-step lambda 0 run on 150-step episodes, before (BASE_CHECKOUT)
# and after (NEW_CHECKOUT) side by side, one torch thread each, on the training-semantics
# study's setup (120 generated scenes seed 0, first 100 training scenes, preset cpu, seed 0).
# Usage: [SEED=s] run6m.sh BASE_CHECKOUT NEW_CHECKOUT ROOT (checkouts as in bench.sh; seed 0
# unless SEED is set; seed s > 0 writes runs named ...-seed<s>); then python3 curves.py ROOT prints
# the curves of every seed found.
[ $# -eq 3 ] || { echo "error: usage: run6m.sh BASE_CHECKOUT NEW_CHECKOUT ROOT" >&2; exit 1; }
BASE=$1 NEW=$2 ROOT=$3
mkdir -p "$ROOT" || exit 1
PY=${PY:-python3}
export NUMBA_NUM_THREADS=1
SEED=${SEED:-0}
SUFFIX=$([ "$SEED" = 0 ] || echo "-seed$SEED")
base() { (cd "$BASE" && PYTHONPATH="$BASE" $PY -c 'from spiced_cli.app import main; main()' "$@"); }
new() { (cd "$NEW" && PYTHONPATH="$NEW" $PY -c 'from spiced_cli.app import main; main()' "$@"); }
[ -d $ROOT/gen120 ] || base data generate $ROOT/gen120 --n 120 --seed 0 || exit 1
args="--limit 100 --steps 6000000 --seed $SEED --episode-steps 150 --kl-coef 0 --threads 1 --checkpoint-every 25 --resume"
( s=$(date +%s); base train rl $ROOT/gen120 --out $ROOT/base-l0-ep150$SUFFIX $args > $ROOT/base$SUFFIX.log 2>&1; echo "rc=$? wall_s=$(( $(date +%s) - s ))" > $ROOT/base$SUFFIX.done ) &
( s=$(date +%s); new train rl $ROOT/gen120 --out $ROOT/new-l0-ep150$SUFFIX $args > $ROOT/new$SUFFIX.log 2>&1; echo "rc=$? wall_s=$(( $(date +%s) - s ))" > $ROOT/new$SUFFIX.done ) &
wait
