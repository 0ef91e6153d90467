#!/usr/bin/env bash
# Start the service on its embedded default (the native prior and the embedded ONNX prior,
# models/prior) at 127.0.0.1:8080, installing ONNX Runtime first if it is missing.
# Extra arguments go to `aquadepth serve` (see `aquadepth serve --help`).
set -euo pipefail
cd "$(dirname "$0")/.."
echo "run: checking ONNX Runtime (installed into .ort/ from the onnxruntime wheel if missing)" >&2
eval "$(scripts/install-ort.sh)"
if [[ ! -x target/release/aquadepth ]]; then
    echo "run: building aquadepth (release); the first build takes several minutes" >&2
else
    echo "run: bringing the release build up to date" >&2
fi
# Cargo's own progress goes to the terminal; the service's log follows once it starts.
cargo build --release --bin aquadepth
echo "run: starting aquadepth serve $* (Ctrl-C stops it; the service logs below)" >&2
exec target/release/aquadepth serve "$@"
