#!/usr/bin/env python3
"""Synthetic check of `seathru` (issue: depth-aware colour restoration), next to the global
methods.

Clean scenes J are voted reference images (UIEB `GT/`, resized) with a row of grey boards
(linear reflectance 0.85, 0.55, 0.3) and a six-patch colour chart pasted at several places,
so each board sits at the range of the pixels under it. Each scene is rendered at a real
measured range map (FLSea `depth/*.tif`, metres; pixels without range take the largest valid
range, as SPEC §8 says the method treats them) through the SPEC §8 model on linear values,

    I_c = J_c exp(-beta_c z) + B_c (1 - exp(-beta_c z)),

for Jerlov water types with the per-channel residual energy ratios N_lambda published for
them (Anwar, Li et al. 2018/2020, UWCNN; beta = -ln N), encoded to sRGB, and restored with
`aquadepth enhance` given the original range file (holes and all). Reported per method and
water type: PSNR against the clean scene, the mean and worst angular error of the grey
boards to neutral (degrees, linear RGB), and the chromaticity spread of the chart patches
relative to the rendered frame's. Boards on pixels without measured range are left out.

Usage: tools/seathru_synthetic.py --aquadepth target/release/aquadepth \
           --flsea ../shared/data/flsea-dev --scenes ../shared/data/uieb-dev/GT [--frames 6]
Needs numpy, pillow, tifffile (not part of the test suite).
"""

import argparse
import json
import math
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import tifffile
from PIL import Image

# UWCNN's N_lambda (R, G, B) per metre for Jerlov types, clear ocean to coastal.
WATER = {
    "I": (0.85, 0.961, 0.982),
    "III": (0.75, 0.885, 0.89),
    "3C": (0.71, 0.82, 0.8),
    "5C": (0.67, 0.73, 0.67),
}
# Veiling light per type: blue in ocean water, green in coastal water.
VEIL = {
    "I": (0.02, 0.12, 0.28),
    "III": (0.03, 0.18, 0.26),
    "3C": (0.04, 0.22, 0.20),
    "5C": (0.05, 0.24, 0.14),
}
GREYS = (0.85, 0.55, 0.3)
CHART = ((0.6, 0.1, 0.1), (0.1, 0.5, 0.1), (0.1, 0.1, 0.6), (0.7, 0.6, 0.1), (0.6, 0.2, 0.5), (0.1, 0.5, 0.6))


def srgb_to_lin(v):
    v = v / 255.0
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def lin_to_srgb(v):
    v = np.clip(v, 0, 1)
    e = np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)
    return np.clip(np.floor(e * 255 + 0.5), 0, 255).astype(np.uint8)


def boards(h, w, k):
    """Board rectangles (y0, y1, x0, x1, reflectance): three greys and a chart, at places
    that move with the scene index so boards fall at many ranges."""
    out = []
    bw, bh = w // 14, h // 10
    spots = [(0.25, 0.15), (0.55, 0.45), (0.8, 0.75), (0.45, 0.8), (0.7, 0.25)]
    for n, (fy, fx) in enumerate(spots[k % 2 : k % 2 + 4]):
        y0, x0 = int(fy * h) - bh // 2, int(fx * w) - bw // 2
        for g, refl in enumerate(GREYS):
            out.append(("grey", y0, y0 + bh // 3, x0 + g * bw // 3, x0 + (g + 1) * bw // 3, (refl,) * 3))
        if n == 0:
            for p, rgb in enumerate(CHART):
                yy = y0 + bh // 3 + (p // 3) * bh // 3
                xx = x0 + (p % 3) * bw // 3
                out.append(("chart", yy, yy + bh // 3, xx, xx + bw // 3, rgb))
    return out


def angle_to_neutral(rgb):
    rgb = np.asarray(rgb, dtype=np.float64)
    n = np.linalg.norm(rgb)
    if n == 0:
        return 90.0
    return math.degrees(math.acos(min(1.0, rgb.sum() / (n * math.sqrt(3)))))


def chroma_spread(lin, patches):
    pts = []
    for (_, y0, y1, x0, x1, _) in patches:
        m = lin[y0:y1, x0:x1].reshape(-1, 3).mean(0)
        s = m.sum()
        pts.append(m[:2] / s if s > 0 else np.zeros(2))
    pts = np.array(pts)
    return float(np.sqrt(((pts - pts.mean(0)) ** 2).sum(1).mean()))


def psnr(a, b):
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return 99.0 if mse == 0 else 10 * math.log10(255 ** 2 / mse)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--aquadepth", required=True)
    ap.add_argument("--flsea", required=True)
    ap.add_argument("--scenes", required=True)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--first", type=int, default=0, help="skip this many range maps (selection vs confirmation sets)")
    ap.add_argument("--methods", default="none,whitebalance,fusion,ancuti2018,seathru")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--points", type=int, default=0, help="also run seathru from this many range points sampled from the map (method seathru-points)")
    args = ap.parse_args()
    depths = sorted(Path(args.flsea, "depth").glob("*_depth.tif"))[args.first : args.first + args.frames]
    scenes = sorted(Path(args.scenes).glob("*.png"))
    methods = args.methods.split(",")
    if args.points:
        methods.append("seathru-points")
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k, dpath in enumerate(depths, start=args.first):
            z = tifffile.imread(dpath).astype(np.float32)
            h, w = z.shape
            valid = np.isfinite(z) & (z > 0)
            zf = np.where(valid, z, z[valid].max())
            scene = Image.open(scenes[(7 * k) % len(scenes)]).convert("RGB").resize((w, h), Image.BICUBIC)
            clean = srgb_to_lin(np.asarray(scene, dtype=np.float64))
            pats = boards(h, w, k)
            for (_, y0, y1, x0, x1, rgb) in pats:
                clean[y0:y1, x0:x1] = rgb
            clean_srgb = lin_to_srgb(clean)
            for wname, nl in WATER.items():
                beta = -np.log(np.array(nl))
                veil = np.array(VEIL[wname])
                t = np.exp(-beta[None, None, :] * zf[..., None])
                raw = lin_to_srgb(clean * t + veil * (1 - t))
                src = Path(tmp, "in.png")
                Image.fromarray(raw).save(src)
                for m in methods:
                    out = Path(tmp, f"out_{m}.png")
                    cmd = [args.aquadepth, "enhance", str(src), "-o", str(out), "--method", m]
                    if m == "seathru":
                        cmd += ["--depth", str(dpath)]
                    if m == "seathru-points":
                        rng = np.random.default_rng(k)
                        ys, xs = np.nonzero(valid)
                        pick = rng.choice(len(ys), size=min(args.points, len(ys)), replace=False)
                        pts = Path(tmp, "points.csv")
                        with open(pts, "w") as f:
                            f.write("row,column,depth\n")
                            for i in pick:
                                f.write(f"{ys[i]},{xs[i]},{z[ys[i], xs[i]]:.4f}\n")
                        cmd = cmd[:-1] + ["seathru", "--points", str(pts)]
                    if m == "none":
                        res = raw
                    else:
                        subprocess.run(cmd, check=True)
                        res = np.asarray(Image.open(out).convert("RGB"))
                    lin = srgb_to_lin(res.astype(np.float64))
                    # Boards on pixels with measured range only (a board in a hole has none).
                    greys = [p for p in pats if p[0] == "grey" and valid[p[1] : p[2], p[3] : p[4]].mean() >= 0.5]
                    ang = [angle_to_neutral(lin[y0:y1, x0:x1].reshape(-1, 3).mean(0)) for (_, y0, y1, x0, x1, _) in greys]
                    chart = [p for p in pats if p[0] == "chart"]
                    spread = chroma_spread(lin, chart) / max(chroma_spread(srgb_to_lin(raw.astype(np.float64)), chart), 1e-9)
                    r = rows.setdefault((m, wname), {"psnr": [], "ang_mean": [], "ang_max": [], "spread": []})
                    r["psnr"].append(psnr(res, clean_srgb))
                    r["ang_mean"].append(float(np.mean(ang)))
                    r["ang_max"].append(float(np.max(ang)))
                    r["spread"].append(spread)
    if args.json:
        print(json.dumps({f"{m}/{wt}": {k: float(np.mean(v)) for k, v in r.items()} for (m, wt), r in rows.items()}))
        return
    print("| method | water | PSNR (dB) | board error mean (°) | worst board (°) | chart spread × raw |")
    print("|---|---|---:|---:|---:|---:|")
    for wname in WATER:
        for m in methods:
            r = rows[(m, wname)]
            print(
                f"| {m} | {wname} | {np.mean(r['psnr']):.2f} | {np.mean(r['ang_mean']):.1f} | "
                f"{np.max(r['ang_max']):.1f} | {np.mean(r['spread']):.2f} |"
            )


if __name__ == "__main__":
    main()
