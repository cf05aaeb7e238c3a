# One device call: the CPU evaluation on the device machine's 16 cores, for several loop variants.
# The machine's cores run evaluate.py's workers (JAX on the CPU, as on a user's machine; MuJoCo renders
# through the NVIDIA driver's EGL, so begin the call with the .gl loaders: bench/device/README.md).
# It builds the procedural benchmark (byte-identical to a local build of the same seed), then runs
#   python evaluate.py --bench runs/bench_paper --out runs/eval/NAME --workers $WORKERS --no-figures -q FLAGS
# for every "NAME FLAGS" line of $VARIANTS, in order, until $BUDGET seconds are spent (a variant that
# does not finish is killed; its finished objects still come back and resume locally). Returns
# $OUT/eval_NAME.tgz per variant (summary.json, scores.csv, table.md, objects/, the log; ~2 MB for
# the 420 objects of the paper benchmark): at most 8 files come back per call, so at most 8 variants.
set -x
T0=$(date +%s)
export JAX_PLATFORMS=cpu MUJOCO_GL=egl
nproc
SCALE=${SCALE:-paper}
# A warm machine keeps the last call's build (ignored outputs stay between calls).
[ -f runs/bench_$SCALE/manifest.jsonl ] || python -m mjx_iad.benchmark build -o runs/bench_$SCALE --scale $SCALE --convert -q || exit 1
echo "bench built after $(( $(date +%s) - T0 )) s"
mkdir -p runs/eval
while read -r NAME FLAGS; do
  [ -z "$NAME" ] && continue
  LEFT=$(( ${BUDGET:-540} - ($(date +%s) - T0) ))
  [ $LEFT -lt 30 ] && { echo "no time left for $NAME"; break; }
  timeout -s TERM $LEFT python evaluate.py --bench runs/bench_$SCALE --out runs/eval/$NAME --workers ${WORKERS:-15} --no-figures -q $FLAGS > runs/eval/$NAME.log 2>&1
  echo "$NAME rc $? after $(( $(date +%s) - T0 )) s"; tail -3 runs/eval/$NAME.log
  cp runs/eval/$NAME.log runs/eval/$NAME/ 2>/dev/null
  tar czf $OUT/eval_$NAME.tgz --exclude='*/twins' -C runs/eval $NAME
done <<< "$VARIANTS"
ls -la $OUT
