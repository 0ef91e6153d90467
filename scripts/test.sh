#!/usr/bin/env bash
# The whole test suite, on a fresh machine: installs what is missing (ONNX Runtime from the
# onnxruntime wheel, cargo-nextest, the deployment linters), then runs every test and prints
# the test runner's summary.
set -euo pipefail
cd "$(dirname "$0")/.."

eval "$(scripts/install-ort.sh)"
command -v cargo-nextest >/dev/null 2>&1 || cargo install cargo-nextest --locked

# Deployment files: hadolint, yamllint and Kubernetes schema validation (no Docker engine needed).
scripts/check-deploy.sh

cargo nextest run --no-fail-fast
cargo test --doc --quiet
