#!/usr/bin/env bash
# Issue 11's GPU checks as one short command, for a session that is lent a GPU machine.
#
# It runs, each bounded in time, with its table written to $OUT (or ./device-check):
#   1. bench/bench_train.py on the GPU and, as the same-run baseline, on 2 of that machine's
#      CPU cores (the same batches, the same configurations);
#   2. bench/bench_ensemble_train.py on the GPU: N = 1 and 10 members, separate against batched.
#
# Usage, from the repository root (the shard sets are any train / val scenario shards, e.g. the
# NGSIM split that `teachers ablate pipelines/ablations/ngsim.yaml` writes):
#     bash bench/device_check.sh runs/ablate-ngsim/data/train-full runs/ablate-ngsim/data/val-full
# Through the device tool, name both shard folders in `carry` (about 21 MB; they are ignored
# by git, so they travel only when carried). The machine's own Python holds torch, numpy,
# pyarrow, scipy, yaml, rich and joblib, which is all these two benchmarks import (polars,
# orjson, numba and the dataset readers are not needed: checked by running both with those
# imports blocked). About 6 minutes on an H100: an estimate, it has not run on one yet.
set -euo pipefail
train=${1:?train shard folder}
val=${2:?val shard folder}
out=${OUT:-device-check}
mkdir -p "$out"
py=${PYTHON:-python3}
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1 TEACHERS_NO_PROGRESS=1
{
  date -u
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv || true
  "$py" -c "import torch; print('torch', torch.__version__, 'cuda', torch.cuda.is_available())"
  nproc
} 2>&1 | tee "$out/machine.txt"
timeout 300 "$py" bench/bench_train.py --shards "$train" --device cpu --threads 2 \
  --steps 20 --rounds 2 2>&1 | tee "$out/bench_train_cpu2.txt"
timeout 120 "$py" bench/bench_train.py --shards "$train" --device cuda --steps 20 --rounds 3 \
  2>&1 | tee "$out/bench_train_cuda.txt"
timeout 240 "$py" bench/bench_ensemble_train.py --train "$train" --val "$val" --device cuda \
  --train-scenarios 1280 --val-scenarios 160 --epochs 3 --members 1,10 --widths 32 \
  --workdir "$(mktemp -d /tmp/bench-ensemble.XXXXXX)" 2>&1 | tee "$out/bench_ensemble_train_cuda.txt"
