# Every GPU measurement of one session in one device call (device time is scarce):
#   bash benchmarks/gpu_session.sh      (on the lent machine, with .whl carried)
# 1. env throughput vs C MuJoCo rollout; 2. a paper-preset training run of the drill with test evaluation.
set -o pipefail
. benchmarks/gpu_setup.sh
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader; nproc
python3 -c "import flax, optax, tensorboardX, tqdm; print('flax', flax.__version__, 'optax', optax.__version__)"
python3 -c "import matplotlib" 2>/dev/null && echo matplotlib ok || echo no matplotlib
timeout 150 python3 benchmarks/throughput.py --objects drill donut --batch-sizes 65536 16384 \
  --steps 30 --repeats 3 --out $OUT/throughput.json 2>&1 | grep -v "warp" | tee $OUT/throughput.log
timeout 230 python3 -m train.trpo --objects drill --preset paper --num-envs 2048 --iterations 8 \
  --checkpoint-every 100 --out /tmp/run_drill --no-progress 2>&1 | grep -v warp | tee $OUT/train_drill.log
cp /tmp/run_drill/metrics.csv $OUT/train_drill_metrics.csv 2>/dev/null; cp /tmp/run_drill/summary.json $OUT/train_drill_summary.json 2>/dev/null
true
