bash bench/device/train_gpu.sh
T=$(( 585 - SECONDS )); echo "bench time left $T s"
if [ $T -gt 60 ]; then TP=$T bash bench/device/bench_tp.sh; fi
