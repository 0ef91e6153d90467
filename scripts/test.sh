#!/usr/bin/env bash
# The whole test suite, on a fresh machine: installs what is missing (ONNX Runtime from the
# onnxruntime wheel, cargo-nextest, the deployment linters, schemathesis, Debian's chromium
# and chromium-driver for the console's browser test, Debian's ffmpeg for the live-source
# tests), then runs every test and prints the test runner's summary.
# Order: one Rust build of every target, linted by clippy as it compiles (below), with the
# installs and the deployment linters running beside it (they wait on the network, not the
# CPU); schemathesis against a live server (the binary the build just made); every Rust test
# (nextest's summary); the doctests.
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
echo "test.sh: installing chromium, ffmpeg, the deployment linters and schemathesis beside the build"
# One apt-get at a time (dpkg's lock): the browser, then ffmpeg for tests/server/http_sources.rs.
{ install_browser && scripts/install-ffmpeg.sh; } >"$logs/browser.log" 2>&1 &
browser=$!
# Deployment files: hadolint, yamllint and Kubernetes schema validation (no Docker engine needed).
scripts/check-deploy.sh >"$logs/deploy.log" 2>&1 &
deploy=$!
scripts/schemathesis.sh --install >"$logs/schemathesis-install.log" 2>&1 &
st_install=$!

# Lints ride on the build: clippy-driver compiles this crate's targets (dependencies are
# compiled by plain rustc), with warnings denied, which is what
# `cargo clippy --all-targets -- -D warnings` checks; CLIPPY_ARGS is how cargo-clippy itself
# hands `-D warnings` to the driver. A separate `cargo clippy` would type-check every
# dependency a second time (metadata only, a different artifact from the build's), which was
# half of a clean run on 2 cores.
clippy_driver="$(rustup which clippy-driver 2>/dev/null || command -v clippy-driver || true)"
if [[ -z "$clippy_driver" ]]; then
    rustup component add clippy
    clippy_driver="$(rustup which clippy-driver)"
fi
export RUSTC_WORKSPACE_WRAPPER="$clippy_driver"
export CLIPPY_ARGS="-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__"

# One build of every target (lib, bins, unit and integration tests, benches, examples). It
# makes target/debug/aquadepth, which the integration tests and schemathesis run, with the
# tests' features, so nothing is built twice.
build_rc=0
cargo build --all-targets || build_rc=$?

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
