#!/usr/bin/env bash
# The shipped weights, from nothing, on one machine with JAX CUDA (see docs/training.md):
#   1. for GEN_S seconds, side by side: ψ data from approach rollouts on MJX and on CPU MuJoCo workers (both label
#      the same way; two seeds, so two disjoint runs), and φ data from random-policy episodes on CPU workers. A
#      time-bounded run keeps every complete shard; re-running resumes;
#   2. ψ and φ trained side by side on the GPU for TRAIN_S seconds each, the best held-out checkpoint kept;
#   3. RECIPE.json beside the weights: these commands, the seeds, the device, versions, data counts, metrics.
#   SEED=0 GEN_S=230 TRAIN_S=200 WORK=/tmp/gp3-weights DEST=gp3jax/weights bash data_gen/make_weights.sh
# MJX_WORKERS=0 skips the MJX generator; PSI_EXTRA="DIR ..." adds ψ data made before (e.g. a long CPU run) to the
# ψ training set and to the recipe.
set -uo pipefail
cd "$(dirname "$0")/.."
SEED=${SEED:-0} GEN_S=${GEN_S:-230} TRAIN_S=${TRAIN_S:-200} CONFIG=${CONFIG:-small} POINTS=${POINTS:-1024}
MJX_WORKERS=${MJX_WORKERS:-4} PSI_WORKERS=${PSI_WORKERS:-6} PHI_WORKERS=${PHI_WORKERS:-5} MJX_BATCH=${MJX_BATCH:-4096}
BATCH=${BATCH:-256} SHARD_SIZE=${SHARD_SIZE:-16}
WORK=${WORK:-/tmp/gp3-weights} DEST=${DEST:-gp3jax/weights}
export PYTHONUNBUFFERED=1 PYTHONPATH=${PYTHONPATH:-}:$PWD
mkdir -p "$WORK" "$DEST"
LOG=$DEST/commands.log
: >"$LOG"
gp3() {  # seconds, then gp3's arguments: logged, and run under that time limit
  local secs=$1; shift
  echo "timeout $secs gp3 $*" >>"$LOG"
  timeout -k 10 "$secs" python3 -m gp3jax.cli "$@"
}
psi() {  # backend seed workers
  gp3 "$GEN_S" generate --kind prehensile --backend "$1" --scenes 1000000 --seed "$2" --num-points "$POINTS" \
    --workers "$3" --mjx-batch "$MJX_BATCH" --shard-size "$SHARD_SIZE" --out "$WORK/psi_$1" >"$WORK/gen_psi_$1.log" 2>&1
}
[ "$MJX_WORKERS" -gt 0 ] && psi mjx "$SEED" "$MJX_WORKERS" &
JAX_PLATFORMS=cpu psi cpu $((SEED + 100)) "$PSI_WORKERS" &
JAX_PLATFORMS=cpu gp3 "$GEN_S" generate --kind priority --scenes 1000000 --seed $((SEED + 1)) --num-points "$POINTS" \
  --workers "$PHI_WORKERS" --shard-size "$SHARD_SIZE" --out "$WORK/phi" >"$WORK/gen_phi.log" 2>&1 &
wait
for f in "$WORK"/gen_*.log; do echo "== $f"; tail -c 400 "$f"; echo; done
PSI_DATA=$(for d in "$WORK"/psi_* ${PSI_EXTRA:-}; do [ -e "$d/shard_00001.npz" ] && echo "$d"; done)

train() {  # net out data...
  local net=$1 out=$2; shift 2
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.4 gp3 $((TRAIN_S + 100)) train --net "$net" --data "$@" --out "$out" \
    --config "$CONFIG" --steps 1000000 --batch-size "$BATCH" --eval-every 250 --eval-batches 16 \
    --time-limit "$TRAIN_S" --seed "$SEED"
}
train prehensile "$DEST/prehensile.npz" $PSI_DATA >"$WORK/train_psi.log" 2>&1 &
train priority "$DEST/priority.npz" "$WORK/phi" >"$WORK/train_phi.log" 2>&1 &
wait
for f in "$WORK"/train_*.log; do echo "== $f"; tail -c 1500 "$f"; echo; done
python3 -m data_gen.recipe --dest "$DEST" --commands "$LOG" --gen-seconds "$GEN_S" --train-seconds "$TRAIN_S" \
  --phi-data "$WORK/phi" --psi-data $PSI_DATA
