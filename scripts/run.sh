#!/usr/bin/env bash
# Start the service on its embedded default (the native prior and the embedded ONNX prior,
# models/prior) at 127.0.0.1:8080, installing ONNX Runtime first if it is missing.
# Extra arguments go to `aquadepth serve` (see `aquadepth serve --help`).
#
# CPU by default. On a machine with an NVIDIA GPU and driver, AQUADEPTH_GPU=1 installs and
# uses the GPU library (.ort-gpu/, scripts/install-ort.sh --gpu) and tries CUDA first:
#   AQUADEPTH_GPU=1 scripts/run.sh            # = --execution-providers cuda,cpu
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ "${AQUADEPTH_GPU:-0}" == 1 ]]; then
    echo "run: checking the GPU ONNX Runtime (installed into .ort-gpu/ from onnxruntime-gpu if missing)" >&2
    eval "$(scripts/install-ort.sh --gpu)"
    export AQUADEPTH_EXECUTION_PROVIDERS="${AQUADEPTH_EXECUTION_PROVIDERS:-cuda,cpu}"
else
    echo "run: checking ONNX Runtime (installed into .ort/ from the onnxruntime wheel if missing)" >&2
    eval "$(scripts/install-ort.sh)"
fi
if [[ ! -x target/release/aquadepth ]]; then
    echo "run: building aquadepth (release); the first build takes several minutes" >&2
else
    echo "run: bringing the release build up to date" >&2
fi
# Cargo's own progress goes to the terminal; the service's log follows once it starts.
cargo build --release --bin aquadepth
echo "run: starting aquadepth serve $* (Ctrl-C stops it; the service logs below)" >&2
exec target/release/aquadepth serve "$@"
