#!/usr/bin/env python3
"""Independent numpy check of `aquadepth evaluate` (issue 12): the metrics with MiDaS's far
cap on random pairs that include pixels with non-positive aligned inverse depth (with and
without --max-depth), a millimetre 16-bit PNG with and without --gt-scale, and a png16 from
`aquadepth depth` evaluated with no parameter against its npy twin.

    python3 tools/check_eval_reference.py --bin target/debug/aquadepth [--cases 60]

Exits 1 on any disagreement (relative error of a metric, scale or shift > 1e-6, or a count that
differs).
"""

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

NAMES = ["abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "silog", "delta1", "delta2", "delta3"]


def reference(pred, gt, align, min_depth=1e-3, max_depth=np.inf):
    """MiDaS-style evaluation of an inverse-relative prediction, from the formulas."""
    g = gt.astype(np.float64)
    p = pred.astype(np.float64)
    v = np.isfinite(g) & (g > min_depth) & (g < max_depth) & np.isfinite(p)
    g, p = g[v], p[v]
    y = 1.0 / g
    if align == "scale-shift":
        a = np.stack([p, np.ones_like(p)], axis=1)
        (s, t), *_ = np.linalg.lstsq(a, y, rcond=None)
    else:
        s, t = 1.0, 0.0
    cap = max_depth if np.isfinite(max_depth) else g.max()
    q = s * p + t
    capped = int((q < 1.0 / cap).sum())
    d = np.clip(1.0 / np.maximum(q, 1.0 / cap), min_depth, max_depth)
    e = np.log(d) - np.log(g)
    ratio = np.maximum(g / d, d / g)
    m = {
        "abs_rel": np.mean(np.abs(g - d) / g),
        "sq_rel": np.mean((g - d) ** 2 / g),
        "rmse": np.sqrt(np.mean((g - d) ** 2)),
        "rmse_log": np.sqrt(np.mean(e**2)),
        "log10": np.mean(np.abs(np.log10(g) - np.log10(d))),
        "silog": 100 * np.sqrt(max(np.mean(e**2) - np.mean(e) ** 2, 0.0)),
        "delta1": np.mean(ratio < 1.25),
        "delta2": np.mean(ratio < 1.25**2),
        "delta3": np.mean(ratio < 1.25**3),
    }
    return m, int(v.sum()), capped, float(s), float(t), int((q <= 0).sum())


def run(binary, *args):
    r = subprocess.run([binary, "evaluate", *args], capture_output=True, text=True)
    return r.returncode, (json.loads(r.stdout) if r.returncode == 0 else None), r.stderr


def rel(a, b):
    return 0.0 if a == b else abs(a - b) / max(abs(a), abs(b))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default="target/debug/aquadepth")
    ap.add_argument("--cases", type=int, default=60)
    args = ap.parse_args()
    rng = np.random.default_rng(17)
    worst, failures, non_positive_cases = 0.0, 0, 0
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for case in range(args.cases):
            h, w = 20 + case % 9, 30 + case % 11
            gt = rng.uniform(0.5, 20.0, (h, w)).astype(np.float32)
            gt[rng.random((h, w)) < 0.05] = 0.0
            a, b = rng.uniform(0.5, 2.5), rng.uniform(-0.1, 0.1)
            pred = (a / np.maximum(gt, 0.5) + b + rng.normal(0, 0.02, (h, w))).astype(np.float32)
            pred[:2] = (b - 0.2 - 0.3 * rng.random((2, w))).astype(np.float32)  # "beyond infinity"
            max_depth = [np.inf, 30.0, 12.0][case % 3]
            align = "none" if case % 4 == 3 else "scale-shift"
            np.save(tmp / "pred.npy", pred)
            np.save(tmp / "gt.npy", gt)
            flags = ["--pred", str(tmp / "pred.npy"), "--gt", str(tmp / "gt.npy"),
                     "--pred-convention", "inverse-relative", "--align", align]
            if np.isfinite(max_depth):
                flags += ["--max-depth", str(max_depth)]
            code, out, err = run(args.bin, *flags)
            if code != 0:
                print(f"case {case}: exit {code}: {err}")
                failures += 1
                continue
            m, valid, capped, s, t, nonpos = reference(pred, gt, align, max_depth=max_depth)
            non_positive_cases += nonpos > 0
            errs = [rel(out[k], m[k]) for k in NAMES]
            errs += [rel(out["alignment"]["scale"], s), rel(out["alignment"]["shift"], t)]
            worst = max(worst, max(errs))
            if max(errs) > 1e-6 or out["valid_pixels"] != valid or out["alignment"]["capped"] != capped:
                print(f"case {case}: mismatch {out} vs {m} valid {valid} capped {capped}")
                failures += 1
        print(f"{args.cases} random pairs ({non_positive_cases} with s·p+t ≤ 0): worst relative error {worst:.2e}")

        # A millimetre 16-bit PNG: exit 2 naming --gt-scale without it, metres with it.
        gt_m = rng.uniform(0.5, 9.0, (24, 32))
        mm = np.round(gt_m * 1000).astype(np.uint16)
        Image.fromarray(mm).save(tmp / "gt_mm.png")
        np.save(tmp / "metric.npy", (gt_m * 1.1).astype(np.float32))
        code, _, err = run(args.bin, "--pred", str(tmp / "metric.npy"), "--gt", str(tmp / "gt_mm.png"))
        ok = code == 2 and "--gt-scale" in err
        print(f"mm PNG without --gt-scale: exit {code}, names --gt-scale: {'--gt-scale' in err}")
        failures += not ok
        code, out, err = run(args.bin, "--pred", str(tmp / "metric.npy"), "--gt", str(tmp / "gt_mm.png"),
                             "--gt-scale", "0.001")
        g = mm.astype(np.float64) * 0.001
        want = np.mean(np.abs(g - (gt_m * 1.1).astype(np.float32)) / g)
        print(f"mm PNG with --gt-scale 0.001: abs_rel {out['abs_rel']:.6f} vs numpy {want:.6f}")
        failures += rel(out["abs_rel"], want) > 1e-6

        # A png16 from `aquadepth depth` with no parameter, against its npy twin.
        frame = (rng.random((48, 64, 3)) * 255).astype(np.uint8)
        Image.fromarray(frame).save(tmp / "frame.png")
        subprocess.run([args.bin, "depth", str(tmp / "frame.png"), "-o", str(tmp / "d.png")],
                       check=True, capture_output=True)
        im = Image.open(tmp / "d.png")
        print("png16 text chunks:", {k: v for k, v in im.text.items() if k.startswith("aquadepth:")})
        twin = (np.asarray(im).astype(np.float64) * (float(im.text["aquadepth:png16-max"]) / 65535)).astype(np.float32)
        np.save(tmp / "twin.npy", twin)
        gt = rng.uniform(1.0, 8.0, (48, 64)).astype(np.float32)
        np.save(tmp / "gt2.npy", gt)
        _, a, _ = run(args.bin, "--pred", str(tmp / "d.png"), "--gt", str(tmp / "gt2.npy"))
        _, b, _ = run(args.bin, "--pred", str(tmp / "twin.npy"), "--gt", str(tmp / "gt2.npy"),
                      "--pred-convention", "inverse-relative")
        same = all(a[k] == b[k] for k in NAMES) and a["alignment"] == b["alignment"]
        print(f"png16 with no parameter == npy twin with --pred-convention: {same}")
        failures += not same
    print("OK" if failures == 0 else f"{failures} FAILURES")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
