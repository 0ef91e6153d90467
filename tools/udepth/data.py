"""RGB-D pairs for training: the pairing rules and ground-truth formats of aquadepth's dataset mode.

Pairing (``src/eval/dataset.rs``): an image (png jpg jpeg tif tiff webp) pairs with the ground
truth (png tif tiff exr npy) whose stem is the image's stem, optionally followed by
``_depth``, ``_abs_depth`` or ``_SeaErra_abs_depth`` (FLSea: ``0003.tiff`` ↔ ``0003_depth.tif``);
an image with none or several matches is skipped and reported. With one folder for both, only
suffixed files can be ground truth.

Ground truth (SPEC §3): float TIFF / EXR / npy in metres; integer PNG (8 or 16 bit) needs
``gt_scale`` (metres per count), since it says nothing about its unit. Invalid pixels
(not finite, ≤ 0) are masked.

Validation metrics (``metrics``) follow SPEC §3 for an inverse-relative prediction: a
least-squares scale and shift in inverse-depth space, ``p ← 1/(s·p + t)`` (``min_depth`` where
``s·p + t ≤ 0``, as ``src/eval`` does), clipped to [min_depth, max_depth], then abs_rel …
delta3 over the valid pixels.
"""

from __future__ import annotations

import os

import numpy as np

IMAGE_EXTS = ("png", "jpg", "jpeg", "tif", "tiff", "webp")
GT_EXTS = ("png", "tif", "tiff", "exr", "npy")
GT_SUFFIXES = ("_SeaErra_abs_depth", "_abs_depth", "_depth")


def _split(name: str) -> tuple[str, str] | None:
    stem, dot, ext = name.rpartition(".")
    return (stem, ext.lower()) if dot and stem else None


def _gt_key(name: str) -> str | None:
    s = _split(name)
    if s is None or s[1] not in GT_EXTS:
        return None
    stem = s[0]
    for suf in GT_SUFFIXES:
        if stem.endswith(suf) and len(stem) > len(suf):
            return stem[: -len(suf)]
    return stem


def pair_folders(images_dir: str, gt_dir: str) -> tuple[list[tuple[str, str, str]], list[tuple[str, str]]]:
    """([(stem, image path, gt path)], [(image name, reason)]) sorted by image name."""
    names = sorted(os.listdir(images_dir))
    same = os.path.realpath(images_dir) == os.path.realpath(gt_dir)
    gts = names if same else sorted(os.listdir(gt_dir))
    if same:
        gts = [g for g in gts if any((_split(g) or ("", ""))[0].endswith(s) for s in GT_SUFFIXES)]
    by_key: dict[str, list[str]] = {}
    for g in gts:
        k = _gt_key(g)
        if k is not None:
            by_key.setdefault(k, []).append(g)
    used = {g for v in by_key.values() for g in v} if same else set()
    pairs, skipped = [], []
    for n in names:
        s = _split(n)
        if s is None or s[1] not in IMAGE_EXTS or n in used:
            continue
        match = by_key.get(s[0], [])
        if len(match) == 1:
            pairs.append((s[0], os.path.join(images_dir, n), os.path.join(gt_dir, match[0])))
        else:
            skipped.append((n, "no ground truth" if not match else f"ambiguous ground truth: {', '.join(match)}"))
    return pairs, skipped


def image_list(folder: str) -> list[str]:
    return [os.path.join(folder, n) for n in sorted(os.listdir(folder)) if (_split(n) or ("", ""))[1] in IMAGE_EXTS]


def read_rgb(path: str) -> np.ndarray:
    """HWC float32 RGB in [0, 1] (8- or 16-bit sources)."""
    from PIL import Image

    with Image.open(path) as im:
        if im.mode in ("I;16", "I;16B", "I"):
            a = np.asarray(im, dtype=np.float32)
            a = a / (65535.0 if a.max() > 255 else 255.0)
            return np.repeat(a[..., None], 3, axis=2)
        return np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0


def read_depth(path: str, gt_scale: float | None = None) -> np.ndarray:
    """HW float32 metres; invalid pixels become 0. Integer PNGs need ``gt_scale``."""
    ext = path.rsplit(".", 1)[-1].lower()
    if ext == "npy":
        d = np.load(path, allow_pickle=False).astype(np.float32)
    elif ext == "exr":
        try:
            import OpenEXR
        except ImportError:
            raise ValueError(f"{path}: reading EXR needs the OpenEXR package (pip install OpenEXR)") from None
        with OpenEXR.File(path) as f:
            ch = f.channels()
            key = next((k for k in ("Z", "Y", "R", "depth") if k in ch), next(iter(ch)))
            d = np.asarray(ch[key].pixels, dtype=np.float32)
    else:
        from PIL import Image

        with Image.open(path) as im:
            floating = im.mode == "F"
            d = np.asarray(im, dtype=np.float32)
        if not floating:
            if gt_scale is None:
                raise ValueError(f"{path}: an integer depth image says nothing about its unit; pass --gt-scale")
            d = d * gt_scale
    if d.ndim == 3:
        d = d[..., 0]
    return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)


def metrics(pred: np.ndarray, gt: np.ndarray, min_depth: float = 1e-3, max_depth: float = np.inf) -> dict | None:
    """SPEC §3 metrics of an inverse-relative ``pred`` (same HW as ``gt``); None when not scorable."""
    valid = np.isfinite(gt) & (gt > min_depth) & (gt < max_depth) & np.isfinite(pred)
    if valid.sum() < 2:
        return None
    g = gt[valid].astype(np.float64)
    p = pred[valid].astype(np.float64)
    a = np.stack([p, np.ones_like(p)], axis=1)
    sol, *_ = np.linalg.lstsq(a, 1.0 / g, rcond=None)
    inv = sol[0] * p + sol[1]
    # as aquadepth's evaluate does: no depth to invert to (≤ 0) counts as below range
    d = np.where(inv > 0, 1.0 / np.where(inv > 0, inv, 1.0), min_depth)
    d = np.clip(d, min_depth, max_depth)
    ratio = np.maximum(g / d, d / g)
    e = np.log(d) - np.log(g)
    return {
        "abs_rel": float(np.mean(np.abs(g - d) / g)),
        "sq_rel": float(np.mean((g - d) ** 2 / g)),
        "rmse": float(np.sqrt(np.mean((g - d) ** 2))),
        "rmse_log": float(np.sqrt(np.mean(e**2))),
        "log10": float(np.mean(np.abs(np.log10(g) - np.log10(d)))),
        "silog": float(100 * np.sqrt(max(np.mean(e**2) - np.mean(e) ** 2, 0.0))),
        "delta1": float(np.mean(ratio < 1.25)),
        "delta2": float(np.mean(ratio < 1.25**2)),
        "delta3": float(np.mean(ratio < 1.25**3)),
    }
