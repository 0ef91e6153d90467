# syntax=docker/dockerfile:1
#
# aquadepth container image: one container serves one machine's worth of queues and ONNX
# Runtime sessions. Build from the repository root:
#
#   docker build -f docker/Dockerfile -t aquadepth:0.1.0 .
#
# The GPU variant (CUDA execution provider; needs the NVIDIA container toolkit to run):
#
#   docker build -f docker/Dockerfile -t aquadepth:0.1.0-gpu \
#     --build-arg ORT_REQUIREMENTS=docker/onnxruntime-gpu-requirements.txt \
#     --build-arg RUNTIME_IMAGE=nvidia/cuda:13.0.1-cudnn-runtime-ubuntu24.04 \
#     --build-arg EXECUTION_PROVIDERS=cuda,cpu .
#
# Every base image is a build argument (PYTHON_IMAGE, RUST_IMAGE, RUNTIME_IMAGE), so a site
# with its own registry mirror builds with `--build-arg RUST_IMAGE=mirror.local/rust:...`.
#
# Stages: `ort` takes libonnxruntime out of the onnxruntime wheel (the only download),
# `builder` compiles the release binary with a dependency-caching layer, `runtime` is a slim
# Debian with the binary, the library, curl for HEALTHCHECK and the repository's models/.
# See docker/README.md for running it and for every setting.

ARG RUST_VERSION=1.95
ARG DEBIAN_SUITE=bookworm
ARG PYTHON_IMAGE=python:3.11-slim-${DEBIAN_SUITE}
ARG RUST_IMAGE=rust:${RUST_VERSION}-${DEBIAN_SUITE}
# The GPU image uses an NVIDIA CUDA + cuDNN runtime (Ubuntu 24.04: its glibc is newer than
# the builder's, so the binary runs on it).
ARG RUNTIME_IMAGE=debian:${DEBIAN_SUITE}-slim

# ---------------------------------------------------------------------------------------------
# ONNX Runtime: the CPU shared library from the PyPI wheel, pinned by version and hash. This
# stage runs on the target platform, so pip picks that platform's wheel (x86_64 or aarch64).
FROM ${PYTHON_IMAGE} AS ort
# onnxruntime (CPU) by default; docker/onnxruntime-gpu-requirements.txt for the GPU image.
ARG ORT_REQUIREMENTS=docker/onnxruntime-requirements.txt
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1
WORKDIR /ort
COPY ${ORT_REQUIREMENTS} ./requirements.txt
# The wheel is a zip: extract only the libraries and the licence files, then add the soname
# link (libonnxruntime.so.1) that ORT_DYLIB_PATH names.
RUN pip download --no-deps --only-binary=:all: --require-hashes -r requirements.txt -d wheel \
    && python -c "import glob, zipfile; z = zipfile.ZipFile(glob.glob('wheel/onnxruntime*.whl')[0]); [z.extract(n, 'x') for n in z.namelist() if n.startswith('onnxruntime/capi/libonnxruntime') or n in ('onnxruntime/LICENSE', 'onnxruntime/ThirdPartyNotices.txt')]" \
    && mkdir -p lib share \
    && mv x/onnxruntime/capi/libonnxruntime* lib/ \
    && mv x/onnxruntime/LICENSE x/onnxruntime/ThirdPartyNotices.txt share/ \
    && ln -s "$(basename lib/libonnxruntime.so.1.*)" lib/libonnxruntime.so.1 \
    && ln -s libonnxruntime.so.1 lib/libonnxruntime.so \
    && test -e lib/libonnxruntime.so.1 \
    && rm -rf wheel x

# ---------------------------------------------------------------------------------------------
# Release build. The first `cargo build` compiles only the dependencies, against placeholder
# sources, so that this layer is reused until Cargo.toml or Cargo.lock changes.
FROM ${RUST_IMAGE} AS builder
# Drop debug info from the shipped binary; panics still name their location.
ENV CARGO_PROFILE_RELEASE_STRIP=debuginfo
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
# benches/ is copied because Cargo.toml declares its targets and cargo checks they exist.
COPY benches ./benches
RUN mkdir -p src \
    && echo 'fn main() {}' > src/main.rs \
    && touch src/lib.rs \
    && cargo build --release --locked --bin aquadepth \
    && rm -rf src
# The real sources (and models/prior, which src/engine embeds with include_bytes!). `touch`
# makes cargo rebuild the crate itself: COPY keeps the files' original, older mtimes.
COPY . .
RUN touch src/main.rs src/lib.rs \
    && cargo build --release --locked --bin aquadepth \
    && install -D -m 0755 target/release/aquadepth /out/aquadepth \
    && mkdir -p models \
    && cp -a models /out/models

# ---------------------------------------------------------------------------------------------
FROM ${RUNTIME_IMAGE} AS runtime
# cpu, or cuda,cpu in the GPU image (docs/engine.md, "Execution providers").
ARG EXECUTION_PROVIDERS=cpu
# curl is the HEALTHCHECK client (the binary has no health subcommand); libstdc++6 is what
# libonnxruntime links beyond glibc (already in the slim image; named so that it stays);
# ffmpeg decodes the live camera sources (`--source`, docs/http.md).
# Versions are not pinned: the base image's suite pins the release, and rebuilding picks up
# Debian's security fixes (see .hadolint.yaml).
RUN apt-get update \
    && apt-get install -y --no-install-recommends curl libstdc++6 ffmpeg \
    && rm -rf /var/lib/apt/lists/*
# A fixed numeric UID/GID, so that Kubernetes' runAsNonRoot can verify it (k8s/deployment.yaml
# uses the same 10001).
RUN groupadd --system --gid 10001 aquadepth \
    && useradd --system --uid 10001 --gid aquadepth --no-create-home \
        --home-dir /nonexistent --shell /usr/sbin/nologin aquadepth
COPY --from=ort /ort/lib/ /opt/onnxruntime/lib/
COPY --from=ort /ort/share/ /usr/share/doc/onnxruntime/
COPY --from=builder /out/aquadepth /usr/local/bin/aquadepth
# The repository's models (models/prior) as a starting point for a models volume; the prior is
# also compiled into the binary, so the image serves it with nothing mounted.
COPY --from=builder /out/models/ /models/
ENV AQUADEPTH_ADDR=0.0.0.0:8080 \
    AQUADEPTH_LOG_FORMAT=json \
    AQUADEPTH_EXECUTION_PROVIDERS=${EXECUTION_PROVIDERS} \
    ORT_DYLIB_PATH=/opt/onnxruntime/lib/libonnxruntime.so.1
USER 10001:10001
# The working directory stays /, so a relative models/prior resolves to /models/prior.
WORKDIR /
EXPOSE 8080
VOLUME ["/models"]
# /healthz answers 200 while the process runs; readiness (/readyz) is for load balancers and
# Kubernetes, not for Docker's restart decisions. The port follows the default AQUADEPTH_ADDR.
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
    CMD ["curl", "--fail", "--silent", "--show-error", "--max-time", "2", "--output", "/dev/null", "http://127.0.0.1:8080/healthz"]
ENTRYPOINT ["/usr/local/bin/aquadepth"]
CMD ["serve"]
