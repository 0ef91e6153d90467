#!/usr/bin/env python3
"""Check `refine=mask` against the call the UDepth authors make.

For every image in IMAGES with a mask in MASKS (same stem), this runs

    aquadepth depth IMG --enhance E --refine none -o raw.npy          # the model's map d
    aquadepth depth IMG --enhance E --refine mask --mask M -o ours.npy

and compares `ours` with the authors' `utils.gf`/`output_result`:

    cv2.ximgproc.guidedFilter(mask, 255·d/max(d), 4, 0.2) · max(d)/255

(opencv-contrib-python-headless). It prints the largest difference as a fraction of the map's
range per frame and fails (exit 1) when any is above --tolerance (default 1e-4).

    python3 tools/mask_refine_check.py --images DIR --masks DIR [--aquadepth target/release/aquadepth]

Needs numpy, opencv-contrib-python-headless (not part of the test suite's requirements).
"""

import argparse
import pathlib
import subprocess
import sys
import tempfile

import cv2
import numpy as np

IMAGE_EXTS = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".webp"}


def depth(binary, image, out, enhance, extra):
    cmd = [binary, "depth", str(image), "-o", str(out), "--enhance", enhance, *extra]
    subprocess.run(cmd, check=True, stderr=subprocess.DEVNULL)
    return np.load(out).astype(np.float64)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--images", required=True, type=pathlib.Path)
    ap.add_argument("--masks", required=True, type=pathlib.Path)
    ap.add_argument("--aquadepth", default="target/release/aquadepth")
    ap.add_argument("--enhance", default="none", help="enhancement before the model (default none)")
    ap.add_argument("--radius", type=int, default=4)
    ap.add_argument("--eps", type=float, default=0.2)
    ap.add_argument("--tolerance", type=float, default=1e-4)
    a = ap.parse_args()

    worst = 0.0
    frames = 0
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        for image in sorted(p for p in a.images.iterdir() if p.suffix.lower() in IMAGE_EXTS):
            masks = [m for m in a.masks.glob(image.stem + ".*") if m.suffix.lower() in IMAGE_EXTS]
            if len(masks) != 1:
                continue
            mask_path = masks[0]
            mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
            d = depth(a.aquadepth, image, tmp / "raw.npy", a.enhance, ["--refine", "none"])
            if mask.shape != d.shape:
                print(f"{image.name}: mask {mask.shape} is not the map's {d.shape}; skipped")
                continue
            extra = ["--refine", "mask", "--mask", str(mask_path),
                     "--gf-radius", str(a.radius), "--gf-eps", str(a.eps)]
            ours = depth(a.aquadepth, image, tmp / "ours.npy", a.enhance, extra)
            m = d.max()
            scaled = (255.0 * d / m).astype(np.float32)
            ref = cv2.ximgproc.guidedFilter(mask, scaled, a.radius, a.eps).astype(np.float64) * m / 255.0
            span = d.max() - d.min()
            diff = float(np.abs(ours - ref).max() / span)
            worst = max(worst, diff)
            frames += 1
            print(f"{image.name}: {d.shape[1]}x{d.shape[0]}, max |ours - cv2| = {diff:.2e} of the range")
    if frames == 0:
        print("no image with a mask of the same stem", file=sys.stderr)
        return 2
    verdict = "ok" if worst <= a.tolerance else "FAIL"
    print(f"{frames} frames, worst {worst:.2e} of the range (tolerance {a.tolerance:.0e}): {verdict}")
    return 0 if worst <= a.tolerance else 1


if __name__ == "__main__":
    sys.exit(main())
