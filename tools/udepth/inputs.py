"""Network inputs: the RMI/RGB input space, synthetic underwater scenes, image folders.

Synthetic frames follow the image formation model the project's tests use,
``I = J·exp(−β_c z) + B_c·(1 − exp(−β_c z))``, over a smooth random depth map ``z``, so that
calibration and verification see underwater-like statistics without any dataset.
"""

from __future__ import annotations

import os

import numpy as np

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".webp", ".bmp")


def to_input_space(rgb: np.ndarray, space: str) -> np.ndarray:
    """HWC float RGB in [0, 1] → HWC input of the given space (SPEC §2)."""
    if space == "rgb":
        return rgb.astype(np.float32)
    if space != "rmi":
        raise ValueError(f"unknown input space {space!r}")
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    luma = 0.299 * r + 0.587 * g + 0.114 * b
    return np.stack([r, np.maximum(g, b), luma], axis=-1).astype(np.float32)


def _smooth_noise(rng: np.random.Generator, h: int, w: int, cells: int) -> np.ndarray:
    """Bilinear up-sampling of a coarse random grid: a cheap smooth field in [0, 1]."""
    gh, gw = cells + 1, round(cells * w / h) + 1
    grid = rng.random((gh, gw))
    ys = np.linspace(0, gh - 1, h)
    xs = np.linspace(0, gw - 1, w)
    y0 = np.minimum(ys.astype(int), gh - 2)
    x0 = np.minimum(xs.astype(int), gw - 2)
    fy = (ys - y0)[:, None]
    fx = (xs - x0)[None, :]
    a = grid[y0][:, x0]
    b = grid[y0][:, x0 + 1]
    c = grid[y0 + 1][:, x0]
    d = grid[y0 + 1][:, x0 + 1]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def synthetic_scene(rng: np.random.Generator, w: int = 640, h: int = 480) -> np.ndarray:
    """One underwater-looking RGB frame (HWC, float32 in [0, 1])."""
    # depth: a receding floor (near at the bottom) plus a few blobs, 0.5 … 12 m
    ramp = np.linspace(1.0, 0.0, h)[:, None] * np.ones((1, w))
    z = 0.5 + 11.5 * np.clip(0.6 * (1 - ramp) + 0.4 * _smooth_noise(rng, h, w, 3), 0, 1)
    for _ in range(rng.integers(1, 4)):
        cy, cx = rng.uniform(0.2, 0.9) * h, rng.uniform(0.1, 0.9) * w
        rad = rng.uniform(0.05, 0.2) * h
        yy, xx = np.ogrid[:h, :w]
        blob = ((yy - cy) ** 2 + (xx - cx) ** 2) < rad**2
        z = np.where(blob, rng.uniform(0.5, 3.0), z)
    # scene radiance J: textured, colourful
    tex = np.stack([_smooth_noise(rng, h, w, int(rng.integers(4, 24))) for _ in range(3)], axis=-1)
    fine = rng.random((h, w, 1)) * 0.15
    j = np.clip(0.15 + 0.75 * tex + fine, 0, 1)
    # water: red attenuates fastest; backscatter blue-green
    beta = np.array([rng.uniform(0.35, 0.7), rng.uniform(0.06, 0.2), rng.uniform(0.04, 0.15)])
    back = np.array([rng.uniform(0.0, 0.15), rng.uniform(0.35, 0.7), rng.uniform(0.4, 0.8)])
    t = np.exp(-beta[None, None, :] * z[..., None])
    img = j * t + back[None, None, :] * (1 - t)
    return np.clip(img, 0, 1).astype(np.float32)


def load_image(path: str, w: int, h: int) -> np.ndarray:
    """An image file as HWC float RGB in [0, 1], resized (bilinear) to w×h."""
    from PIL import Image

    with Image.open(path) as im:
        im = im.convert("RGB")
        if im.size != (w, h):
            im = im.resize((w, h), Image.BILINEAR)
        return np.asarray(im, dtype=np.float32) / 255.0


def image_files(folder: str) -> list[str]:
    out = []
    for root, _dirs, files in os.walk(folder):
        out += [os.path.join(root, f) for f in files if f.lower().endswith(IMAGE_EXTS)]
    return sorted(out)


def batch_nchw(frames: list[np.ndarray], space: str) -> np.ndarray:
    return np.stack([to_input_space(f, space).transpose(2, 0, 1) for f in frames]).astype(np.float32)
