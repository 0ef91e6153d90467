#!/usr/bin/env bash
# The whole test suite, on a fresh machine: installs what is missing (ONNX Runtime from the
# onnxruntime wheel, cargo-nextest, the deployment linters, schemathesis, Debian's chromium
# and chromium-driver for the console's browser test), then runs every test and prints the
# test runner's summary.
# Order: deployment linters, schemathesis against a live server, then every Rust test
# (nextest's summary), then the doctests.
set -euo pipefail
cd "$(dirname "$0")/.."

eval "$(scripts/install-ort.sh)"
command -v cargo-nextest >/dev/null 2>&1 || cargo install cargo-nextest --locked

# The console's browser test (tests/server/http_console.rs) drives headless Chromium.
if ! command -v chromium >/dev/null 2>&1 || ! command -v chromedriver >/dev/null 2>&1; then
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium chromium-driver
fi

# Deployment files: hadolint, yamllint and Kubernetes schema validation (no Docker engine needed).
scripts/check-deploy.sh

# The live API against its own OpenAPI document (schemathesis, auth on, bounded, fixed seed).
cargo build --bin aquadepth
scripts/schemathesis.sh target/debug/aquadepth

cargo nextest run --no-fail-fast
cargo test --doc --quiet
