#!/usr/bin/env bash
# The whole test suite, on a fresh machine: installs what is missing (ONNX Runtime from the
# onnxruntime wheel, cargo-nextest, the deployment linters, schemathesis, Debian's chromium
# and chromium-driver for the console's browser test), then runs every test and prints the
# test runner's summary.
# Order: the Rust build of every test target, with the installs and the deployment linters
# running beside it (they wait on the network, not the CPU); schemathesis against a live server
# (the binary the build just made); every Rust test (nextest's summary); the doctests.
set -euo pipefail
cd "$(dirname "$0")/.."

eval "$(scripts/install-ort.sh)"
command -v cargo-nextest >/dev/null 2>&1 || cargo install cargo-nextest --locked

logs="$(mktemp -d)"
trap 'rm -rf "$logs"' EXIT

# The console's browser test (tests/server/http_console.rs) drives headless Chromium.
install_browser() {
    if ! command -v chromium >/dev/null 2>&1 || ! command -v chromedriver >/dev/null 2>&1; then
        local sudo=""
        [ "$(id -u)" -eq 0 ] || sudo="sudo"
        $sudo apt-get update -qq
        DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq chromium chromium-driver
    fi
}
echo "test.sh: installing chromium, the deployment linters and schemathesis beside the build"
install_browser >"$logs/browser.log" 2>&1 &
browser=$!
# Deployment files: hadolint, yamllint and Kubernetes schema validation (no Docker engine needed).
scripts/check-deploy.sh >"$logs/deploy.log" 2>&1 &
deploy=$!
scripts/schemathesis.sh --install >"$logs/schemathesis-install.log" 2>&1 &
st_install=$!

# One build of every test target; it also makes target/debug/aquadepth (the integration tests
# run it), with the same features as the tests, so nothing is built twice.
build_rc=0
cargo nextest run --no-run || build_rc=$?

setup_rc=0
for job in "browser:$browser" "deploy:$deploy" "schemathesis-install:$st_install"; do
    name="${job%%:*}"
    if ! wait "${job##*:}"; then
        echo "test.sh: $name failed:"
        cat "$logs/$name.log"
        setup_rc=1
    elif [[ $name == deploy ]]; then
        cat "$logs/$name.log"
    fi
done
((build_rc == 0)) || exit "$build_rc"
((setup_rc == 0)) || exit 1

# The live API against its own OpenAPI document (schemathesis, auth on, bounded, fixed seed).
scripts/schemathesis.sh target/debug/aquadepth

cargo nextest run --no-fail-fast
cargo test --doc --quiet
