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
# Environment: ORT_VERSION (default 1.31.1), PYTHON (default python3),
#              AQUADEPTH_ORT_DIR (default <repo>/.ort).
set -euo pipefail

ORT_VERSION="${ORT_VERSION:-1.31.1}"
PYTHON="${PYTHON:-python3}"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dest="${AQUADEPTH_ORT_DIR:-$root/.ort}"
wheel_dir="$dest/wheel"
lib_dir="$dest/lib"
lib="$lib_dir/libonnxruntime.so"

if [[ -f "$lib" && "$(cat "$lib_dir/VERSION" 2>/dev/null || true)" == "$ORT_VERSION" ]]; then
    echo "install-ort: ONNX Runtime $ORT_VERSION already installed in $lib_dir" >&2
else
    mkdir -p "$wheel_dir" "$lib_dir"
    shopt -s nullglob
    wheels=("$wheel_dir"/onnxruntime-"$ORT_VERSION"-*.whl)
    if ((${#wheels[@]} == 0)); then
        echo "install-ort: downloading the onnxruntime==$ORT_VERSION wheel with pip" >&2
        "$PYTHON" -m pip download --quiet --no-deps --only-binary=:all: \
            "onnxruntime==$ORT_VERSION" -d "$wheel_dir" >&2
        wheels=("$wheel_dir"/onnxruntime-"$ORT_VERSION"-*.whl)
    fi
    if ((${#wheels[@]} == 0)); then
        echo "install-ort: pip produced no onnxruntime-$ORT_VERSION wheel in $wheel_dir" >&2
        exit 1
    fi
    # Python's zipfile rather than unzip, which minimal images lack. The wheel stores the
    # library under its versioned name (no symlinks in wheels), so the unversioned name that the
    # loader looks for is written as a copy of it.
    "$PYTHON" - "${wheels[0]}" "$lib_dir" "$ORT_VERSION" <<'PY'
import os, shutil, sys, zipfile

wheel, lib_dir, version = sys.argv[1], sys.argv[2], sys.argv[3]
found = []
with zipfile.ZipFile(wheel) as zf:
    for member in zf.namelist():
        base = os.path.basename(member)
        if member.startswith("onnxruntime/capi/") and base.startswith("libonnxruntime.so"):
            target = os.path.join(lib_dir, base)
            tmp = target + ".part"
            with zf.open(member) as src, open(tmp, "wb") as dst:
                shutil.copyfileobj(src, dst)
            os.chmod(tmp, 0o755)
            os.replace(tmp, target)
            found.append(target)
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
    echo "install-ort: installed ONNX Runtime $ORT_VERSION into $lib_dir" >&2
fi

echo "# ONNX Runtime $ORT_VERSION: $lib"
echo "export ORT_DYLIB_PATH=$lib"
