#!/usr/bin/env bash
# Prepared GPU check (issue 18, deliverable 5): install the GPU onnxruntime wheel and PyTorch
# into a virtual environment, then run tools/gpu_check.py on an exported UDepth folder.
#
#   tools/gpu_check.sh MODEL_DIR CHECKPOINT [TRAIN_IMAGES TRAIN_GT]
#
# Wheels come from the package registry by name, or from $WHEELS (a folder of wheels, for a
# machine with no network: pip install --no-index --find-links "$WHEELS"). A PyTorch already
# installed with CUDA is reused (--system-site-packages). Results go to stdout; the short
# training run writes under $OUT (or /tmp).
set -euo pipefail
model=${1:?MODEL_DIR}
ckpt=${2:?CHECKPOINT}
here=$(cd "$(dirname "$0")" && pwd)
venv=${VENV:-/tmp/venv-udepth-gpu}
python3 -m venv --system-site-packages "$venv"
pip=("$venv/bin/pip" install -q)
if [ -n "${WHEELS:-}" ]; then pip+=(--no-index --find-links "$WHEELS"); fi
"$venv/bin/python" -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)' 2>/dev/null \
  || "${pip[@]}" torch==2.15.0
"${pip[@]}" onnxruntime-gpu==1.31.1 onnx==1.23.2 numpy pillow
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
args=(--model "$model" --checkpoint "$ckpt")
if [ $# -ge 4 ]; then args+=(--train-images "$3" --train-gt "$4"); fi
"$venv/bin/python" "$here/gpu_check.py" "${args[@]}"
