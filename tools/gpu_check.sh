#!/usr/bin/env bash
# Prepared GPU check (issue 18 deliverable 5, issue "serve on GPUs" deliverable 5): install the
# GPU onnxruntime wheel and PyTorch into a virtual environment, run tools/gpu_check.py on an
# exported UDepth folder (the authors' PyTorch against ONNX Runtime CUDA), then start the
# service itself with --execution-providers cuda and report the provider it really got, its
# deviation from the CPU service on the same frame (gate 1e-3), and frames per second of
# /depth and of `bench depth` on the GPU. Everything runs under $LIMIT_S (default 480 s).
#
#   tools/gpu_check.sh MODEL_DIR CHECKPOINT [TRAIN_IMAGES TRAIN_GT]
#
# Wheels come from the package registry by name, or from $WHEELS (a folder of wheels, for a
# machine with no network: pip install --no-index --find-links "$WHEELS"). A PyTorch already
# installed with CUDA is reused (--system-site-packages). Results go to stdout; the short
# training run writes under $OUT (or /tmp).
set -euo pipefail
# One time limit for the whole check: a device machine is lent by the minute.
if [ -z "${_GPU_CHECK_TIMED:-}" ]; then
  _GPU_CHECK_TIMED=1 exec timeout "${LIMIT_S:-480}" "$0" "$@"
fi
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

# ---- the service on the GPU (needs target/release/aquadepth; scripts/install-ort.sh --gpu)
root=$(cd "$here/.." && pwd)
bin="$root/target/release/aquadepth"
frame=${FRAME:-/tmp/aquadepth-gpu-frame.png}
if [ ! -f "$frame" ]; then
  # A 640x480 synthetic underwater frame when none is given (FRAME=path.png).
  "$venv/bin/python" - "$frame" <<'PY'
import sys, numpy as np
from PIL import Image
y, x = np.mgrid[0:480, 0:640] / 480.0
z = 1.0 + 6.0 * y
j = np.stack([0.6 + 0.3 * np.sin(9 * x), 0.5 + 0.2 * np.cos(7 * y), 0.4 + 0.0 * x], -1)
beta, b = np.array([0.5, 0.12, 0.08]), np.array([0.05, 0.35, 0.45])
i = j * np.exp(-beta * z[..., None]) + b * (1 - np.exp(-beta * z[..., None]))
Image.fromarray((np.clip(i, 0, 1) * 255).astype(np.uint8)).save(sys.argv[1])
PY
fi
if [ ! -x "$bin" ]; then
  echo "service check skipped: build $bin first (cargo build --release)"; exit 0
fi
eval "$("$root/scripts/install-ort.sh" --gpu)"
name=$(grep -m1 '^name' "$model/manifest.toml" | cut -d'"' -f2)
serve() { # $1 providers, $2 port
  "$bin" serve --addr "127.0.0.1:$2" --models "$model" --default-model "$name" \
    --execution-providers "$1" --workers 2 >"/tmp/aquadepth-$1.log" 2>&1 &
  for _ in $(seq 1 120); do curl -sf "127.0.0.1:$2/readyz" >/dev/null && return; sleep 1; done
  echo "the $1 service did not become ready:"; tail -5 "/tmp/aquadepth-$1.log"; exit 1
}
serve cuda 18301
serve cpu 18302
trap 'kill $(jobs -p) 2>/dev/null || true' EXIT
curl -sf 127.0.0.1:18301/models | python3 -c 'import json,sys; print("4. service provider:", [(m["name"], m.get("execution_provider")) for m in json.load(sys.stdin)["models"]])'
for port in 18301 18302; do
  curl -sf --max-time 60 --data-binary @"$frame" -H 'content-type: image/png' \
    "127.0.0.1:$port/depth?format=npy&enhance=none&refine=none" -o "/tmp/aquadepth-$port.npy"
done
python3 - <<'PY'
import numpy as np
a, b = np.load("/tmp/aquadepth-18301.npy"), np.load("/tmp/aquadepth-18302.npy")
print(f"5. /depth max |cuda - cpu| = {float(np.abs(a - b).max()):.3e} (gate 1e-3)")
PY
start=$(date +%s.%N)
for _ in $(seq 1 100); do
  curl -sf --max-time 30 --data-binary @"$frame" -H 'content-type: image/png' "127.0.0.1:18301/depth" -o /dev/null &
  [ "$(jobs -r | wc -l)" -ge 4 ] && wait -n
done
wait
end=$(date +%s.%N)
python3 -c "print(f'6. /depth on cuda: {100 / ($end - $start):.1f} frames/s (100 frames, 4 in flight)')"
timeout 120 "$bin" bench depth "$frame" --model "$model" --execution-providers cuda --frames 50 \
  | python3 -c 'import json,sys; d=json.loads(sys.stdin.read()); print(f"7. bench depth on {d[\"execution_provider\"]}: total {d[\"total_ms\"]} ms, infer {d[\"infer_ms\"]} ms, {1000 / d[\"total_ms\"]:.1f} frames/s")'
