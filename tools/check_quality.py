#!/usr/bin/env python3
"""Check aquadepth's enhancement-quality scores against independent implementations.

Run by hand, never from the test suite:

    python3 tools/check_quality.py --binary target/release/aquadepth \\
        --images ../shared/data/lsui/input --references ../shared/data/lsui/GT \\
        [--methods none,fusion,ancuti] [--xueleichen PATH/TO/nevaluate.py]

Both sides must score the same pixels, and JPEG decoders differ (aquadepth's pure-Rust decoder
and libjpeg-turbo, which Pillow and OpenCV use, disagree by a few levels at some samples), so
every image and reference is first decoded once with Pillow and written as PNG. For every
pair and method the script then asks aquadepth for the scores of that one pair
(`aquadepth evaluate-enhance` on folders holding only those PNGs, JSON), writes aquadepth's
enhanced image with `aquadepth enhance` (PNG, lossless), and recomputes:

- PSNR with scikit-image's `peak_signal_noise_ratio(reference, image, data_range=255)`;
- SSIM with scikit-image's `structural_similarity(gaussian_weights=True, sigma=1.5,
  use_sample_covariance=False, data_range=255)` on the luma 0.299R + 0.587G + 0.114B (float64);
- with --xueleichen (a checkout of xueleichen/PSNR-SSIM-UCIQE-UIQM-Python, commit a5913356,
  file nevaluate.py): UIQM and UCIQE from its `nmetrics` on the decoded uint8 image, run
  unchanged except for aliases that numpy >= 1.24 and scikit-image >= 0.19 removed
  (`np.int`, `np.float`, `skimage.measure.compare_*`) and a guard for all-black blocks, where
  its logAMEE divides 0 by 0 (that block then counts m = 0, as in aquadepth). Its UICM subtracts uint8 arrays,
  which wrap around; aquadepth uses signed differences (docs/enhancement.md), so the script
  also prints the reference UIQM with that one term recomputed on signed values
  (`uiqm_ref_signed`), which is what aquadepth must match.

It prints a Markdown table per image and method and the largest absolute differences.
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import types

import numpy as np
from PIL import Image
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".webp")


def luma(x):
    x = x.astype(np.float64)
    return 0.299 * x[..., 0] + 0.587 * x[..., 1] + 0.114 * x[..., 2]


def read(path):
    return np.asarray(Image.open(path).convert("RGB"))


def load_xueleichen(path):
    """Import nevaluate.py with the removed numpy/scikit-image aliases restored."""
    import skimage.measure

    np.int = int  # removed in numpy 1.24; the script uses them as plain int/float
    np.float = float
    skimage.measure.compare_psnr = peak_signal_noise_ratio
    skimage.measure.compare_ssim = structural_similarity
    mod = types.ModuleType("nevaluate")
    mod.__file__ = path
    with open(path, encoding="utf-8") as f:
        exec(compile(f.read(), path, "exec"), mod.__dict__)
    # An all-black 8×8 block makes logamee divide 0 by 0 (ZeroDivisionError); give that
    # block m = 0, as aquadepth does, by making the PLIP sum of 0 and 0 a tiny positive number.
    plipsum = mod.plipsum
    mod.plipsum = lambda i, j, gamma=1026: plipsum(i, j, gamma) or 5e-324
    return mod


def uicm(rgb):
    """UICM as Panetta et al. define it, with the trimming of the reference (0.1 each end,
    int(0.1*N) values); rgb may be uint8 (wrapping, as the reference) or int."""
    rg = rgb[:, :, 0] - rgb[:, :, 1]
    yb = (rgb[:, :, 0] + rgb[:, :, 1]) / 2 - rgb[:, :, 2]
    out = []
    for d in (rg, yb):
        s = np.sort(d, axis=None).astype(np.float64)
        t = int(0.1 * s.size)
        kept = s[t : s.size - t]
        out.append((kept.mean(), ((kept - kept.mean()) ** 2).mean()))
    (mrg, vrg), (myb, vyb) = out
    return -0.0268 * math.sqrt(mrg**2 + myb**2) + 0.1586 * math.sqrt(vrg + vyb)


def ours(binary, image, reference, method, tmp):
    """aquadepth's scores of one image (a PNG path) for one method, and its enhanced image."""
    d_img, d_ref = os.path.join(tmp, "img"), os.path.join(tmp, "ref")
    for d in (d_img, d_ref):
        os.makedirs(d, exist_ok=True)
        for f in os.listdir(d):
            os.unlink(os.path.join(d, f))
    os.symlink(os.path.abspath(image), os.path.join(d_img, "x.png"))
    os.symlink(os.path.abspath(reference), os.path.join(d_ref, "x.png"))
    out = subprocess.run(
        [binary, "evaluate-enhance", "--images", d_img, "--references", d_ref,
         "--compare", method, "--format", "json", "--workers", "1"],
        check=True, capture_output=True, text=True,
    ).stdout
    scores = json.loads(out)["results"][method]
    png = os.path.join(tmp, "enhanced.png")
    subprocess.run([binary, "enhance", image, "-o", png, "--method", method], check=True)
    return scores, read(png)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--binary", required=True)
    p.add_argument("--images", required=True)
    p.add_argument("--references", required=True)
    p.add_argument("--methods", default="none")
    p.add_argument("--xueleichen", help="path to nevaluate.py of xueleichen/PSNR-SSIM-UCIQE-UIQM-Python")
    a = p.parse_args()
    ref_mod = load_xueleichen(a.xueleichen) if a.xueleichen else None
    refs = {os.path.splitext(f)[0]: f for f in os.listdir(a.references) if f.lower().endswith(EXTS)}
    worst = {}

    def note(key, d):
        worst[key] = max(worst.get(key, 0.0), abs(d))

    cols = ["image", "method", "psnr", "Δpsnr", "ssim", "Δssim"]
    if ref_mod:
        cols += ["uiqm", "uiqm_ref", "uiqm_ref_signed", "Δuiqm", "uciqe", "uciqe_ref", "Δuciqe"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    with tempfile.TemporaryDirectory() as tmp:
        for name in sorted(os.listdir(a.images)):
            stem, ext = os.path.splitext(name)
            if ext.lower() not in EXTS or stem not in refs:
                continue
            img_png, ref_png = os.path.join(tmp, "in.png"), os.path.join(tmp, "ref.png")
            Image.fromarray(read(os.path.join(a.images, name))).save(img_png)
            ref = read(os.path.join(a.references, refs[stem]))
            Image.fromarray(ref).save(ref_png)
            for m in a.methods.split(","):
                s, out = ours(a.binary, img_png, ref_png, m, tmp)
                psnr = peak_signal_noise_ratio(ref, out, data_range=255)
                ssim = structural_similarity(luma(ref), luma(out), gaussian_weights=True, sigma=1.5,
                                             use_sample_covariance=False, data_range=255)
                ours_psnr = math.inf if s["psnr"] is None else s["psnr"]
                dp = 0.0 if ours_psnr == psnr else ours_psnr - psnr
                note("psnr", dp)
                note("ssim", s["ssim"] - ssim)
                row = [name, m, f"{ours_psnr:.6f}", f"{dp:.1e}", f"{s['ssim']:.6f}", f"{s['ssim'] - ssim:.1e}"]
                if ref_mod:
                    uiqm_ref, uciqe_ref = ref_mod.nmetrics(out)
                    signed = uiqm_ref + 0.0282 * (uicm(out.astype(np.int64)) - uicm(out))
                    note("uiqm (vs reference with signed UICM)", s["uiqm"] - signed)
                    note("uiqm (vs reference as published)", s["uiqm"] - uiqm_ref)
                    note("uciqe", s["uciqe"] - uciqe_ref)
                    row += [f"{s['uiqm']:.6f}", f"{uiqm_ref:.6f}", f"{signed:.6f}", f"{s['uiqm'] - signed:.1e}",
                            f"{s['uciqe']:.6f}", f"{uciqe_ref:.6f}", f"{s['uciqe'] - uciqe_ref:.1e}"]
                print("| " + " | ".join(row) + " |", flush=True)
    print()
    for k, v in worst.items():
        print(f"largest |difference| in {k}: {v:.3e}")


if __name__ == "__main__":
    sys.exit(main())
