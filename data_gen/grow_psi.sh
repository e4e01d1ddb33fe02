#!/usr/bin/env bash
# More ψ data and a fine-tuning of ψ on all of it, on one machine with JAX CUDA and many cores:
#   1. for GEN_S seconds, approach rollouts on CPU MuJoCo (PSI_WORKERS processes) into $GEN/cpu_$SEED; a
#      time-bounded run keeps every complete shard, and re-running resumes it;
#   2. for TRAIN_S seconds on the GPU, ψ fine-tuned from INIT (default: the shipped weights) on every ψ folder
#      under $GEN, the best held-out checkpoint kept at $DEST/prehensile.npz with its metrics and curve;
#   3. beside it, commands.log (what ran), <folder>.manifest.json (seeds, counts, label statistics) and
#      stage.json, the fine-tuning as RECIPE.json records it (`python -m data_gen.recipe --append-stage`).
#   SEED=300 GEN_S=300 TRAIN_S=200 GEN=.gen/psi DEST=out/psi bash data_gen/grow_psi.sh
# GEN_S=0 or TRAIN_S=0 skips that part; LABELS=sim-and-oracle trains on those targets of `gp3 train --labels`;
# GRIPPER=robotiq labels with robosuite's 2F-85 (`gp3 generate --gripper`), on scenes retrievable by it.
# The rollouts run on CPU cores because MJX made 0.21× their rollouts per hour on the same host
# (benchmarks/results/datagen.json); the GPU trains.
set -uo pipefail
cd "$(dirname "$0")/.."
SEED=${SEED:-300} GEN_S=${GEN_S:-300} TRAIN_S=${TRAIN_S:-200} PSI_WORKERS=${PSI_WORKERS:-$(nproc)}
POINTS=${POINTS:-1024} SHARD_SIZE=${SHARD_SIZE:-16} BATCH=${BATCH:-256} LR=${LR:-3e-4}
INIT=${INIT:-gp3jax/weights/prehensile.npz} GEN=${GEN:-.gen/psi} DEST=${DEST:-out/psi} LABELS=${LABELS:-sim}
GRIPPER=${GRIPPER:-box}
export PYTHONUNBUFFERED=1 PYTHONPATH=${PYTHONPATH:-}:$PWD
mkdir -p "$GEN" "$DEST"
LOG=$DEST/commands.log
gp3() {  # seconds, then gp3's arguments: logged, and run under that time limit
  local secs=$1; shift
  echo "timeout $secs gp3 $*" >>"$LOG"
  timeout -k 10 "$secs" python3 -m gp3jax.cli "$@"
}
if [ "$GEN_S" -gt 0 ]; then
  JAX_PLATFORMS=cpu gp3 "$GEN_S" generate --kind prehensile --backend cpu --scenes 1000000 --seed "$SEED" \
    --num-points "$POINTS" --workers "$PSI_WORKERS" --shard-size "$SHARD_SIZE" --gripper "$GRIPPER" --out "$GEN/cpu_$SEED" \
    >"$GEN/gen_cpu_$SEED.log" 2>&1
  tail -c 300 "$GEN/gen_cpu_$SEED.log"; echo
fi
DATA=$(for d in "$GEN"/*/; do [ -e "$d/shard_00001.npz" ] && echo "${d%/}"; done)
for d in $DATA; do cp "$d/manifest.json" "$DEST/$(basename "$d").manifest.json"; done
python3 -c "import json, sys; [print(f, json.load(open(f))['counts']) for f in sys.argv[1:]]" "$DEST"/*.manifest.json
if [ "$TRAIN_S" -gt 0 ] && [ -n "$DATA" ]; then
  gp3 $((TRAIN_S + 120)) train --net prehensile --data $DATA --init "$INIT" --out "$DEST/prehensile.npz" \
    --config small --steps 1000000 --batch-size "$BATCH" --eval-every 500 --eval-batches 32 --lr "$LR" \
    --labels "$LABELS" --time-limit "$TRAIN_S" --seed 0 >"$DEST/train.log" 2>&1
  tail -c 1500 "$DEST/train.log"; echo
fi
if [ -s "$DEST/prehensile.npz.metrics.jsonl" ]; then  # the stage, with this machine's device and versions
  mapfile -t CMDS < <(sed "s#$DEST/##g" "$LOG")
  python3 -m data_gen.recipe --dest "$DEST" --fine-tuned prehensile --commands "${CMDS[@]}" --data $DATA \
    --metrics "$DEST/prehensile.npz.metrics.jsonl" --stage-out "$DEST/stage.json"
fi
