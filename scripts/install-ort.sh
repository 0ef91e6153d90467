#!/usr/bin/env bash
# Installs the ONNX Runtime shared library that aquadepth loads at run time (ort, load-dynamic).
#
# It downloads the `onnxruntime` wheel of the pinned version with pip (by package name, from the
# index pip is configured with), and extracts only `onnxruntime/capi/libonnxruntime.so*` into
# <repo>/.ort/lib. Nothing else is downloaded. Running it again is a no-op once the library of
# that version is in place.
#
# Output (stdout) is meant for `eval "$(scripts/install-ort.sh)"`: a comment line naming the
# library, then `export ORT_DYLIB_PATH=...`. Progress goes to stderr.
#
# `--gpu` installs the GPU library instead, into <repo>/.ort-gpu: the `onnxruntime-gpu` wheel
# of the same pinned version with its `cuda` and `cudnn` extras (the NVIDIA CUDA runtime,
# cuFFT, cuRAND, NVRTC, cuBLAS and cuDNN wheels, by package name, at the major versions the
# onnxruntime-gpu wheel itself requires), and extracts libonnxruntime*.so* (CUDA and TensorRT
# provider libraries included) and the NVIDIA libraries into .ort-gpu/lib. It then also
# prints `export LD_LIBRARY_PATH=...`, since the CUDA provider loads the CUDA libraries by
# name. TensorRT's own libraries are not on the package index as wheels ONNX Runtime names;
# install them from NVIDIA for the `tensorrt` provider. The driver is the host's.
#
# Environment: ORT_VERSION (default 1.31.1), PYTHON (default python3),
#              AQUADEPTH_ORT_DIR (default <repo>/.ort, or <repo>/.ort-gpu with --gpu).
set -euo pipefail

gpu=0
for arg in "$@"; do
    case "$arg" in
        --gpu) gpu=1 ;;
        *) echo "usage: scripts/install-ort.sh [--gpu]" >&2; exit 2 ;;
    esac
done

ORT_VERSION="${ORT_VERSION:-1.31.1}"
PYTHON="${PYTHON:-python3}"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if ((gpu)); then
    dest="${AQUADEPTH_ORT_DIR:-$root/.ort-gpu}"
    package="onnxruntime-gpu[cuda,cudnn]==$ORT_VERSION"
    wheel_glob="onnxruntime_gpu-$ORT_VERSION-*.whl"
    # The extras pull the NVIDIA wheels; their own dependencies (numpy, protobuf...) are not
    # needed for the libraries, so everything is fetched and only libraries are kept.
    deps=()
    stamp="gpu-$ORT_VERSION"
else
    dest="${AQUADEPTH_ORT_DIR:-$root/.ort}"
    package="onnxruntime==$ORT_VERSION"
    wheel_glob="onnxruntime-$ORT_VERSION-*.whl"
    deps=(--no-deps)
    stamp="$ORT_VERSION"
fi
wheel_dir="$dest/wheel"
lib_dir="$dest/lib"
lib="$lib_dir/libonnxruntime.so"

if [[ -f "$lib" && "$(cat "$lib_dir/VERSION" 2>/dev/null || true)" == "$stamp" ]]; then
    echo "install-ort: ONNX Runtime $stamp already installed in $lib_dir" >&2
else
    mkdir -p "$wheel_dir" "$lib_dir"
    shopt -s nullglob
    # shellcheck disable=SC2206
    wheels=("$wheel_dir"/$wheel_glob)
    if ((${#wheels[@]} == 0 || gpu)); then
        # pip keeps the files already in the folder, so a rerun only fetches what is missing.
        echo "install-ort: downloading $package with pip" >&2
        "$PYTHON" -m pip download --quiet "${deps[@]}" --only-binary=:all: \
            "$package" -d "$wheel_dir" >&2
        # shellcheck disable=SC2206
        wheels=("$wheel_dir"/$wheel_glob)
    fi
    if ((${#wheels[@]} == 0)); then
        echo "install-ort: pip produced no $wheel_glob in $wheel_dir" >&2
        exit 1
    fi
    # Python's zipfile rather than unzip, which minimal images lack. The wheel stores the
    # library under its versioned name (no symlinks in wheels), so the unversioned name that the
    # loader looks for is written as a copy of it.
    "$PYTHON" - "${wheels[0]}" "$lib_dir" "$stamp" "$wheel_dir" "$gpu" <<'PY'
import glob, os, re, shutil, sys, zipfile

wheel, lib_dir, version, wheel_dir, gpu = sys.argv[1:6]


def extract(zf, member):
    target = os.path.join(lib_dir, os.path.basename(member))
    tmp = target + ".part"
    with zf.open(member) as src, open(tmp, "wb") as dst:
        shutil.copyfileobj(src, dst)
    os.chmod(tmp, 0o755)
    os.replace(tmp, target)
    return target


found = []
with zipfile.ZipFile(wheel) as zf:
    for member in zf.namelist():
        base = os.path.basename(member)
        # libonnxruntime.so.*, and with the GPU wheel its provider libraries too.
        if member.startswith("onnxruntime/capi/") and base.startswith("libonnxruntime"):
            path = extract(zf, member)
            if base.startswith("libonnxruntime.so"):
                found.append(path)
if gpu == "1":
    # The CUDA libraries of the NVIDIA wheels (nvidia/<part>/lib/lib*.so*), flat.
    so = re.compile(r"^nvidia/[^/]+/lib/lib[^/]+\.so(\.[0-9]+)*$")
    nvidia = sorted(glob.glob(os.path.join(wheel_dir, "nvidia_*.whl")))
    if not nvidia:
        sys.exit("install-ort: no nvidia_* wheel was downloaded with onnxruntime-gpu[cuda,cudnn]")
    for w in nvidia:
        with zipfile.ZipFile(w) as zf:
            for member in zf.namelist():
                if so.match(member):
                    extract(zf, member)
if not found:
    sys.exit(f"install-ort: {wheel} holds no onnxruntime/capi/libonnxruntime.so*")
plain = os.path.join(lib_dir, "libonnxruntime.so")
if plain not in found:
    versioned = max(found, key=len)
    shutil.copyfile(versioned, plain + ".part")
    os.chmod(plain + ".part", 0o755)
    os.replace(plain + ".part", plain)
with open(os.path.join(lib_dir, "VERSION"), "w") as f:
    f.write(version + "\n")
PY
    echo "install-ort: installed ONNX Runtime $stamp into $lib_dir" >&2
fi

echo "# ONNX Runtime $stamp: $lib"
echo "export ORT_DYLIB_PATH=$lib"
if ((gpu)); then
    echo "export LD_LIBRARY_PATH=$lib_dir\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
fi
