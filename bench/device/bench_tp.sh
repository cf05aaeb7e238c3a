set -x
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
R=$OUT/r; mkdir -p $R
timeout ${TP:-300} python bench/train_throughput.py --actions-per-state 16 4 1 --steps 10 --objects 110 --workdir /tmp/tc --json $R/train_tp.json > $R/train_tp.log 2>&1; echo "tp rc $?"; tail -20 $R/train_tp.log
tar czf $OUT/results.tgz -C $OUT r
