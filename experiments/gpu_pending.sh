#!/usr/bin/env bash
# The GPU measurements the open issues still wait for, each short enough for one ≤ 10-minute device call.
#
#   bash experiments/gpu_pending.sh OUT_DIR ik|dmp|fig3 [SEED]
#
#   ik    IK solves/s at batch 1024 and 65,536 (issue 3; target ≥ 100,000/s)
#   dmp   Cartesian DMP rollouts at 65,536 / 262,144, this code against the previous one (issue 2; target 10^7/s);
#         needs the previous dmp.py as gpu_payload/dmp_7548386.py (git show 7548386:jaxho/dmp.py) on machines
#         without the git history
#   fig3  Fig. 3 at the paper's sizes, one seed per call (issue 5); afterwards, here:
#         python experiments/fig3_prediction_errors.py --merge OUT/fig3_prediction_errors_gpu_s*.json --tag gpu
set -euo pipefail
out=${1:?usage: gpu_pending.sh OUT_DIR ik|dmp|fig3 [SEED]}
job=${2:?usage: gpu_pending.sh OUT_DIR ik|dmp|fig3 [SEED]}
mkdir -p "$out"
case "$job" in
  ik) python experiments/bench_ik.py --batch 1024 65536 --no-mink --out "$out/bench_ik_gpu.json" ;;
  dmp)
    against=7548386
    [ -f gpu_payload/dmp_7548386.py ] && against=gpu_payload/dmp_7548386.py
    python experiments/bench_dmp.py --no-reference --batch 1 1024 65536 262144 --int-dt 0.01 --against "$against" \
      --out "$out/bench_dmp_gpu.json" ;;
  fig3)
    seed=${3:-0}
    python experiments/fig3_prediction_errors.py --hidden 256 --tf-layers 4 --steps 3000 --seeds "$seed" \
      --device-batch 256 --tag "gpu_s$seed" --out-dir "$out" ;;
  *) echo "unknown job '$job' (ik, dmp or fig3)" >&2; exit 2 ;;
esac
