#!/usr/bin/env bash
# Start the service on its embedded default (the native prior and the embedded ONNX prior,
# models/prior) at 127.0.0.1:8080, installing ONNX Runtime first if it is missing.
# Extra arguments go to `aquadepth serve` (see `aquadepth serve --help`).
set -euo pipefail
cd "$(dirname "$0")/.."
eval "$(scripts/install-ort.sh)"
exec cargo run --release --quiet -- serve "$@"
