# One device call: train the motion prior (gpu preset) inside a time budget, export the bundle.
# RESUME=1 continues the run in runs/gpu (carried back from an earlier call) instead of starting one.
# EXTRA: more train.py flags (e.g. EXTRA="--size small --points 512"); BENCH=1 first times the
# backbone's gradient variants (bench/backbone_step.py, about a minute) and takes that from the budget.
# On a cold H100 the gpu preset's set-up (330 training + 100 validation objects, compiles, the first
# validation pass) took 238 s before its first step (2026-12-21): a smaller BUDGET trains nothing.
# On a cold H200 with --init and 128 actions per state it took ~340 s (2026-12-25): BUDGET=380 trained
# 66 steps. Give a cold machine BUDGET >= 500, or resume on a warm one.
if [ "${BUDGET:-530}" -lt 300 ]; then
  echo "BUDGET=${BUDGET} s is below the ~240 s the gpu preset needs before its first step; use BUDGET >= 300" >&2
  exit 2
fi
# A persistent compilation cache in the (git-ignored) .jax_cache: a RESUME=1 call on the still-warm
# machine (within its 30 s idle window) then starts training 11 s after launch instead of ~190 s
# (2026-12-21, H100: set-up + compiles 190 s cold, 11 s warm with the cache and runs/gpu kept there).
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$PWD/.jax_cache}
export JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=${JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS:-2}
set -x
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
R=$OUT/r; mkdir -p $R
T0=$(date +%s)
if [ -n "$BENCH" ]; then
  timeout 150 python bench/backbone_step.py --variants gather scatter --no-forward --steps 5 --json $R/backbone.json > $R/backbone.log 2>&1; echo "backbone rc $?"; tail -9 $R/backbone.log
  BUDGET=$(( ${BUDGET:-530} - ($(date +%s) - T0) ))
fi
RES=""; if [ -n "$RESUME" ] && [ -d runs/gpu ]; then RES="--resume"; fi
timeout -s TERM $(( ${BUDGET:-530} + 30 )) python train.py --preset gpu $EXTRA $RES --out runs/gpu --time-budget ${BUDGET:-530} --log-every 25 --validate-every 500 --checkpoint-every 1000 --no-progress > $R/train.log 2>&1
RC=$?; echo "train rc $RC after $(( $(date +%s) - T0 )) s"
if [ $RC -ne 0 ] && [ -z "$RES" ] && [ $(( $(date +%s) - T0 )) -lt 240 ]; then
  tail -30 $R/train.log
  LEFT=$(( 540 - ($(date +%s) - T0) ))
  rm -rf runs/gpu
  timeout -s TERM $((LEFT + 15)) python train.py --preset gpu $EXTRA --states 32 --out runs/gpu --time-budget $LEFT --log-every 25 --validate-every 500 --checkpoint-every 1000 --no-progress > $R/train_retry.log 2>&1
  echo "retry rc $?"; tail -5 $R/train_retry.log
fi
tail -12 $R/train.log
cp runs/gpu/motion_prior/params.msgpack $OUT/params.msgpack
cp runs/gpu/motion_prior/config.json runs/gpu/motion_prior/card.json runs/gpu/*.csv runs/gpu/*.png runs/gpu/summary.json $R/ 2>/dev/null
cp runs/gpu/config.json $R/run_config.json 2>/dev/null
cp -r runs/gpu/tb $R/ 2>/dev/null
tar czf $OUT/results.tgz -C $OUT r
# The run folder for a later --resume, <= 15 MiB a piece (8 files come back per call): the latest
# orbax checkpoint only; objects/ and val_objects/ are regenerated from their seeds (a 607-step run's
# whole folder made 8 pieces).
LATEST=$(ls runs/gpu/checkpoints | grep -E '^[0-9]+$' | sort -n | tail -1)
OLD=$(ls runs/gpu/checkpoints | grep -E '^[0-9]+$' | sort -n | head -n -1 | sed 's#^#--exclude=gpu/checkpoints/#')
tar czf /tmp/run.tgz --exclude=gpu/tb --exclude=gpu/objects --exclude=gpu/val_objects $OLD -C runs gpu && split -b 15M -d /tmp/run.tgz $OUT/run.tgz.
echo "latest checkpoint $LATEST"
ls -la $OUT
