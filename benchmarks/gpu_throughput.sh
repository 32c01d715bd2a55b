# All GPU throughput work of issue 7 in one device call: bash benchmarks/gpu_throughput.sh
set -o pipefail
. benchmarks/gpu_setup.sh
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader; nproc
python3 benchmarks/throughput.py --objects drill donut tape bottle hammer --batch-sizes 16384 65536 \
  --steps 30 --repeats 3 --out $OUT/throughput.json 2>&1 | grep -v "warp" | tee $OUT/throughput.log
