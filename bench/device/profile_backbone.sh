# One device call: where the backbone's training step goes (bench/backbone_step.py: the scatter
# baseline and the gather-only gradients, same call), then the training throughput of both
# (bench/train_throughput.py, K = 16).
set -x
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
R=$OUT/r; mkdir -p $R
timeout ${BB:-240} python bench/backbone_step.py --json $R/backbone.json > $R/backbone.log 2>&1; echo "backbone rc $?"; tail -12 $R/backbone.log
timeout ${TP:-300} python bench/train_throughput.py --actions-per-state 16 --gradients gather scatter --steps ${STEPS:-8} --objects 110 --workdir /tmp/tc --json $R/train_tp.json > $R/train_tp.log 2>&1; echo "tp rc $?"; tail -8 $R/train_tp.log
tar czf $OUT/results.tgz -C $OUT r
