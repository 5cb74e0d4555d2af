#!/usr/bin/env bash
# The GPU measurements the open issues still wait for, each short enough for one ≤ 10-minute device call.
#
#   bash experiments/gpu_pending.sh OUT_DIR ik|dmp|dmp-unroll|train|train-wave[-unroll|-batches]|train-auto|train-fused|train-bf16|train-store|fig3 [SEED]
#
#   ik          IK solves/s at batch 1024 and 65,536 (issue 3; target ≥ 100,000/s), MJX and chain kinematics
#   dmp         Cartesian DMP rollouts at 1 … 262,144, RK4 and Heun, this code against an earlier one (issue 2;
#               target 10^7/s);
#               DMP_AGAINST=COMMIT (default a11656e, the code last measured on a GPU) needs that dmp.py as
#               gpu_payload/dmp_COMMIT.py (git show COMMIT:jaxho/dmp.py) on machines without the git history
#   dmp-unroll  DMPConfig.unroll 1 / 4 / 10 against each other at 1024 and 262,144 (issue 2)
#   train       LSTM train step against PyTorch cuDNN at B = 256 / 4096 (issue 5)
#   train-wave  the same with the wavefront LSTM stack against layer after layer (issue 5); UNROLL=N sets the
#               scan unroll (default auto = 5)
#   train-wave-unroll  the wavefront stack at B = 4096 with scan unroll 1 / 10 / 47 (full), each beside cuDNN bf16
#   train-wave-batches the wavefront against layer after layer at B = 256 / 1024 / 2048 (bf16 and f32, no torch)
#   train-auto  the default schedule (wavefront="auto") against layer after layer and cuDNN at B = 256 / 4096
#   train-fused the fused Pallas LSTM kernel: the device check and one layer's forward + backward at B = 4096
#               with the default tiles against the XLA scan and cuDNN, then other tiles one process each (60 s
#               cap: some tiles compile for minutes), then the train step — the default (fused at 4096 in bf16)
#               against layer after layer and cuDNN (issue 5); FUSED_CONFIGS="16x64x4 …" (block_b x block_h x
#               warps) and FUSED_BATCH="4096 256" narrow it
#   train-bf16  the default bf16-matmul step and the whole model in bf16 (jaxho_bf16all, autocast's setting) beside
#               cuDNN bf16 autocast and f32 at B = 4096 / 256 (issue 5)
#   train-store the fused kernel's bf16 storage of gates and input projections (the default with bf16 matmuls)
#               against float32 storage: one layer at two tiles, the train step at B = 4096 beside the previous
#               defaults, the whole model in bf16 and cuDNN, then training curves of the storages (issue 5)
#   fig3  Fig. 3 at the paper's sizes, one seed per call (issue 5); afterwards, here:
#         python experiments/fig3_prediction_errors.py --merge OUT/fig3_prediction_errors_gpu_s*.json --tag gpu
set -euo pipefail
usage="usage: gpu_pending.sh OUT_DIR ik|dmp|dmp-unroll|train|train-wave[-unroll|-batches]|train-auto|train-fused|train-bf16|train-store|fig3 [SEED]"
out=${1:?$usage}
job=${2:?$usage}
mkdir -p "$out"
case "$job" in
  ik) python experiments/bench_ik.py --batch 1024 65536 --no-mink --out "$out/bench_ik_gpu.json" ;;
  dmp)
    against=${DMP_AGAINST:-a11656e}
    [ -f "gpu_payload/dmp_$against.py" ] && against="gpu_payload/dmp_$against.py"
    python experiments/bench_dmp.py --no-reference --batch 1 1024 65536 262144 --int-dt 0.01 --against "$against" \
      --integrator rk4 heun --rounds 8 --out "$out/bench_dmp_gpu.json" ;;
  dmp-unroll)
    python experiments/bench_dmp.py --no-reference --batch 1024 262144 --int-dt 0.01 --unroll 1 4 10 --rounds 8 \
      --out "$out/bench_dmp_gpu_unroll.json" ;;
  train)
    python experiments/bench_train.py --device-batch 256 4096 --rounds 12 --threads 16 --stream-samples 100 \
      --variants jaxho_f32,jaxho_bf16,jaxho_bf16_perstep,torch_f32,torch_bf16 --out "$out/bench_train_gpu.json" ;;
  train-wave)
    python experiments/bench_train.py --device-batch 256 4096 --rounds 10 --threads 16 --stream-samples 50 \
      --unroll "${UNROLL:-auto}" --variants jaxho_bf16_layers,jaxho_bf16_wave,jaxho_f32_wave,torch_f32,torch_bf16 \
      --out "$out/bench_train_gpu_wave_u${UNROLL:-auto}.json" ;;
  train-wave-unroll)
    for u in 1 10 47; do
      python experiments/bench_train.py --device-batch 4096 --rounds 8 --threads 16 --stream-samples 10 --unroll "$u" \
        --variants jaxho_bf16_wave,torch_bf16 --out "$out/bench_train_gpu_wave_unroll$u.json"
    done ;;
  train-wave-batches)
    python experiments/bench_train.py --device-batch 256 1024 2048 --rounds 10 --threads 16 --stream-samples 10 \
      --no-torch --variants jaxho_bf16_layers,jaxho_bf16_wave,jaxho_f32_layers,jaxho_f32_wave \
      --out "$out/bench_train_gpu_wave_batches.json" ;;
  train-auto)
    python experiments/bench_train.py --device-batch 256 4096 --rounds 8 --threads 16 --stream-samples 10 \
      --variants jaxho_bf16,jaxho_bf16_layers,jaxho_f32,torch_f32,torch_bf16 --out "$out/bench_train_gpu_auto.json" ;;
  train-fused)
    python experiments/bench_lstm_fused.py --batch 4096 --rounds 10 --configs 16x128x4 --out "$out/bench_lstm_fused.json"
    for c in ${FUSED_CONFIGS:-16x64x4 16x128x8 16x256x4}; do
      timeout 60 python experiments/bench_lstm_fused.py --batch 4096 --rounds 10 --no-check --no-torch --configs "$c" \
        --out "$out/bench_lstm_fused_$c.json" || echo "tiles $c: no result within 60 s"
    done
    python experiments/bench_train.py --device-batch ${FUSED_BATCH:-4096 256} --rounds 8 --threads 16 --stream-samples 10 \
      --variants jaxho_bf16,jaxho_bf16_layers,torch_bf16,torch_f32 --out "$out/bench_train_gpu_fused.json" ;;
  train-bf16)
    python experiments/bench_train.py --device-batch 4096 256 --rounds 10 --threads 16 --stream-samples 5 \
      --variants jaxho_bf16,jaxho_bf16all,torch_bf16,torch_f32 --out "$out/bench_train_gpu_bf16all.json" ;;
  train-store)
    python experiments/bench_lstm_fused.py --batch 4096 --rounds 10 --configs 16x128x4 16x256x8 --stores auto float32 \
      --out "$out/bench_lstm_fused_store.json"
    python experiments/bench_train.py --device-batch 4096 --rounds 10 --threads 16 --stream-samples 0 \
      --variants jaxho_bf16,jaxho_bf16_fused128,jaxho_bf16_fusedold,jaxho_bf16all,torch_bf16,torch_f32 \
      --out "$out/bench_train_gpu_store.json"
    python experiments/fused_store_training.py --batch 4096 --steps 600 --log-every 100 \
      --out "$out/fused_store_training.json" ;;
  fig3)
    seed=${3:-0}
    python experiments/fig3_prediction_errors.py --hidden 256 --tf-layers 4 --steps 3000 --seeds "$seed" \
      --device-batch 256 --tag "gpu_s$seed" --out-dir "$out" ;;
  *) echo "unknown job '$job' (ik, dmp, dmp-unroll, train, train-wave, train-wave-unroll, train-wave-batches, train-auto, train-fused, train-bf16, train-store or fig3)" >&2; exit 2 ;;
esac
