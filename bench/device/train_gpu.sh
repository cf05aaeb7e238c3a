# One device call: train the motion prior (gpu preset) inside a time budget, export the bundle.
set -x
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
R=$OUT/r; mkdir -p $R
T0=$(date +%s)
timeout -s TERM $(( ${BUDGET:-530} + 30 )) python train.py --preset gpu --out runs/gpu --time-budget ${BUDGET:-530} --log-every 25 --validate-every 500 --checkpoint-every 1000 --no-progress > $R/train.log 2>&1
RC=$?; echo "train rc $RC after $(( $(date +%s) - T0 )) s"
if [ $RC -ne 0 ] && [ $(( $(date +%s) - T0 )) -lt 240 ]; then
  tail -30 $R/train.log
  LEFT=$(( 540 - ($(date +%s) - T0) ))
  rm -rf runs/gpu
  timeout -s TERM $((LEFT + 15)) python train.py --preset gpu --states 32 --out runs/gpu --time-budget $LEFT --log-every 25 --validate-every 500 --checkpoint-every 1000 --no-progress > $R/train_retry.log 2>&1
  echo "retry rc $?"; tail -5 $R/train_retry.log
fi
tail -12 $R/train.log
cp runs/gpu/motion_prior/params.msgpack $OUT/params.msgpack
cp runs/gpu/motion_prior/config.json runs/gpu/motion_prior/card.json runs/gpu/*.csv runs/gpu/*.png runs/gpu/summary.json $R/ 2>/dev/null
cp runs/gpu/config.json $R/run_config.json 2>/dev/null
cp -r runs/gpu/tb $R/ 2>/dev/null
tar czf $OUT/results.tgz -C $OUT r; ls -la $OUT
