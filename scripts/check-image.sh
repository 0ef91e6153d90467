#!/usr/bin/env bash
# Build the container image from this checkout, start it, wait for /readyz and send one
# /depth: the image works, not just builds. Uses whichever engine is present: docker, podman,
# or buildah (build only: buildah runs no containers, so podman is then needed to start it).
#
#   scripts/check-image.sh [--gpu] [extra build arguments...]
#
# --gpu builds the GPU variant (docker/onnxruntime-gpu-requirements.txt on the CUDA runtime
# base) and starts it with --gpus all (docker) / --device nvidia.com/gpu=all (podman).
# Base images can be redirected to a local mirror with build arguments, e.g.
#   scripts/check-image.sh --build-arg RUST_IMAGE=mirror.local/rust:1.95-bookworm
# Exits 0 when the image served a depth map; 2 when no container engine is installed.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

gpu=0
build_args=()
for arg in "$@"; do
  if [[ $arg == --gpu ]]; then gpu=1; else build_args+=("$arg"); fi
done

engine=""
unusable=()
for e in docker podman buildah; do
  command -v "$e" >/dev/null 2>&1 || continue
  # A docker client without a reachable daemon cannot build anything.
  if [[ $e == docker ]] && ! docker info >/dev/null 2>&1; then
    unusable+=("docker (installed, but its daemon is not reachable)")
    continue
  fi
  engine=$e
  break
done
if [[ -z $engine ]]; then
  echo "check-image: no usable container engine (docker, podman or buildah): nothing was built." >&2
  for u in "${unusable[@]}"; do echo "check-image: found $u" >&2; done
  echo "check-image: install one (Debian: apt-get install podman) and run this again." >&2
  exit 2
fi
runner=$engine
if [[ $engine == buildah ]]; then
  runner=$(command -v podman || true)
  [[ -n $runner ]] || { echo "check-image: buildah can build but not run the image; install podman too." >&2; exit 2; }
fi

tag=aquadepth:check
run_gpu=()
if ((gpu)); then
  tag=aquadepth:check-gpu
  build_args+=(--build-arg ORT_REQUIREMENTS=docker/onnxruntime-gpu-requirements.txt
    --build-arg RUNTIME_IMAGE=nvidia/cuda:13.0.1-cudnn-runtime-ubuntu24.04
    --build-arg EXECUTION_PROVIDERS=cuda,cpu)
  if [[ $runner == *docker ]]; then run_gpu=(--gpus all); else run_gpu=(--device nvidia.com/gpu=all); fi
fi

echo "check-image: building $tag with $engine" >&2
if [[ $engine == buildah ]]; then
  buildah bud -f docker/Dockerfile -t "$tag" "${build_args[@]}" .
else
  "$engine" build -f docker/Dockerfile -t "$tag" "${build_args[@]}" .
fi

name="aquadepth-check-$$"
port=${PORT:-18090}
cleanup() { "$runner" rm -f "$name" >/dev/null 2>&1 || true; }
trap cleanup EXIT
"$runner" run -d --name "$name" -p "127.0.0.1:$port:8080" "${run_gpu[@]}" "$tag" >/dev/null
url="http://127.0.0.1:$port"
for _ in $(seq 1 120); do
  if curl -sf "$url/readyz" >/dev/null; then break; fi
  sleep 1
done
if ! curl -sf "$url/readyz" >/dev/null; then
  echo "check-image: the container did not become ready; its log:" >&2
  "$runner" logs "$name" >&2 || true
  exit 1
fi
# One frame: a 64x48 PNG made here (python3's zlib, no image library needed).
png=$(mktemp)
python3 - "$png" <<'PY'
import struct, sys, zlib
w, h = 64, 48
raw = b"".join(b"\0" + bytes(v for x in range(w) for v in (20 + x, 90 + y, 120)) for y in range(h))
chunk = lambda t, d: struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))
open(sys.argv[1], "wb").write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))
PY
headers=$(curl -sf -D - -o /dev/null --data-binary @"$png" -H 'content-type: image/png' "$url/depth?model=prior-onnx")
rm -f "$png"
echo "$headers" | grep -i '^x-model: prior-onnx' >/dev/null || { echo "check-image: /depth did not answer a depth map: $headers" >&2; exit 1; }
provider=$(curl -sf "$url/models" | python3 -c 'import json,sys; print([m.get("execution_provider") for m in json.load(sys.stdin)["models"] if m["name"]=="prior-onnx"][0])')
echo "check-image: OK -- $tag built with $engine, ready, /depth answered (prior-onnx on $provider)"
