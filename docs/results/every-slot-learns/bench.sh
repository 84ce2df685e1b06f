#!/bin/sh
# Interleaved before/after benchmarks of issue 25 on one store (run on a quiet machine).
# Usage: bench.sh BASE_CHECKOUT NEW_CHECKOUT STORE ANCHOR_CKPT OUT
#   BASE_CHECKOUT, NEW_CHECKOUT: git checkouts (e.g. `git worktree add --detach /tmp/base c9ad12d`)
#   run with the same python (PY, default python3) on PYTHONPATH=checkout;
#   STORE: `spiced data generate STORE --n 200 --seed 0`; ANCHOR_CKPT: any BC anchor (spiced train bc).
# Writes OUT/NAME.json per run and OUT/log with the load averages at each start and end.
[ $# -eq 5 ] || { echo "error: usage: bench.sh BASE_CHECKOUT NEW_CHECKOUT STORE ANCHOR_CKPT OUT" >&2; exit 1; }
BASE=$1 NEW=$2 S=$3 A=$4 OUT=$5
PY=${PY:-python3}
mkdir -p "$OUT" || exit 1
base() { (cd "$BASE" && PYTHONPATH="$BASE" $PY -c 'from spiced_cli.app import main; main()' "$@"); }
new() { (cd "$NEW" && PYTHONPATH="$NEW" $PY -c 'from spiced_cli.app import main; main()' "$@"); }
run() { name=$1; shift; echo "$name start $(cut -d' ' -f1-3 /proc/loadavg)" >> "$OUT/log"
        "$@" > "$OUT/$name.json" 2> "$OUT/$name.err"; echo "$name end $(cut -d' ' -f1-3 /proc/loadavg)" >> "$OUT/log"; }
for i in 1 2 3; do
  run base_cpu_$i base bench train "$S" --preset cpu --repeats 3 --json
  run new_cpu_$i new bench train "$S" --preset cpu --repeats 3 --json
  run new_kl_0.25_$i new bench train "$S" --preset cpu --repeats 3 --anchor "$A" --kl-sample 0.25 --json
  run base_sim_$i base bench sim "$S" --json
  run new_sim_$i new bench sim "$S" --json
done
run new_kl_0.5_1 new bench train "$S" --preset cpu --repeats 3 --anchor "$A" --kl-sample 0.5 --json
run new_kl_1.0_1 new bench train "$S" --preset cpu --repeats 3 --anchor "$A" --kl-sample 1.0 --json
for i in 1 2; do
  run base_paper_$i base bench train "$S" --preset paper --repeats 3 --json
  run new_paper_$i new bench train "$S" --preset paper --repeats 3 --json
done
run new_paper_kl_0.25_1 new bench train "$S" --preset paper --repeats 3 --anchor "$A" --kl-sample 0.25 --json
echo done >> "$OUT/log"
