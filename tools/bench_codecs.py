#!/usr/bin/env python3
"""Response-path codec benchmark (issue 17): decoding against Pillow, and every depth
encoding against the depth work itself, on real frames at 640x480, 968x608 and 3840x2160.

Both sides run in the same process tree, interleaved per file, so they see the same machine:
  * decoding: each real frame is transcoded (in a temporary folder, never the repository) to
    PNG, JPEG q90, LZW TIFF with the horizontal predictor, lossy WebP q90 and lossless WebP;
    Pillow's ``Image.open(...).convert("RGB")`` is timed against aquadepth's decoder
    (``aquadepth bench depth --enhance none --refine none --format npy``, ``decode_ms``);
  * encoding: ``aquadepth bench depth FRAME --format F`` with the ``/depth`` defaults
    (``enhance=fusion``, ``refine=guided``) for every format: ``encode_ms`` against
    ``enhance_ms + infer_ms + postprocess_ms`` of the same run, and the size of the output;
  * read-back: each frame's png16, colormap and npy outputs (``aquadepth depth``) are opened
    with Pillow and numpy (independent zlib/PNG readers), and the png16 levels must equal
    numpy's own quantisation of the npy map, ``round(clip(d / max, 0, 1) * 65535)``.

Usage:
    python3 tools/bench_codecs.py --bin target/release/aquadepth [--data ../shared/data]
        [--frames 15] [--only decode|encode]
Prints Markdown tables (medians in ms).
"""

import argparse
import io
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from PIL import Image

SIZES = [
    ("640x480", "usod10k-samples/images/00002.png"),
    ("968x608", "flsea-dev/rgb/0003.tiff"),
    ("3840x2160", "raw/dnnet_Show4K_Original1.jpg"),
]
DEPTH_FORMATS = ["png16", "exr", "npy", "colormap"]


def transcode(src: Path, out: Path) -> dict:
    """The real frame in each input format the service decodes."""
    img = Image.open(src).convert("RGB")
    files = {}
    for name, kw in [
        ("png", dict(format="PNG")),
        ("jpeg", dict(format="JPEG", quality=90)),
        ("tiff", dict(format="TIFF", compression="tiff_lzw", tiffinfo={317: 2})),
        ("webp", dict(format="WEBP", quality=90)),
        ("webp-lossless", dict(format="WEBP", lossless=True)),
    ]:
        path = out / f"{src.stem}.{name}"
        img.save(path, **kw)
        files[name] = path
    return files


def pillow_decode_ms(path: Path, frames: int) -> float:
    data = path.read_bytes()
    times = []
    for i in range(frames + 2):
        t = time.perf_counter()
        im = Image.open(io.BytesIO(data))
        im = im.convert("RGB")
        im.load()
        dt = time.perf_counter() - t
        if i >= 2:
            times.append(dt * 1e3)
    return statistics.median(times)


def bench_depth(binary: str, image: Path, frames: int, *extra: str) -> dict:
    cmd = [binary, "bench", "depth", str(image), "--frames", str(frames), "--warmup", "2", *extra]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def check_readback(binary: str, image: Path, tmp: Path) -> str:
    """Encode `image` as npy, png16 and colormap with the CLI and read the files back with
    numpy and Pillow; raises on any disagreement, returns a one-line summary."""
    import numpy as np

    outs = {}
    for fmt, ext in [("npy", "npy"), ("png16", "png"), ("colormap", "png")]:
        outs[fmt] = tmp / f"{image.stem}.{fmt}.{ext}"
        subprocess.run(
            [binary, "depth", str(image), "--format", fmt, "-o", str(outs[fmt])],
            check=True,
            capture_output=True,
        )
    d = np.load(outs["npy"])
    png16 = Image.open(outs["png16"])
    top = float(png16.text["aquadepth:png16-max"])
    levels = np.asarray(png16, dtype=np.uint16)
    want = np.where(np.isfinite(d), np.round(np.clip(d.astype(np.float64) / top, 0, 1) * 65535), 0)
    if levels.shape != d.shape or not np.array_equal(levels, want.astype(np.uint16)):
        raise SystemExit(f"png16 of {image} does not read back as numpy's quantisation of its npy")
    cmap = np.asarray(Image.open(outs["colormap"]).convert("RGB"))
    if cmap.shape != d.shape + (3,):
        raise SystemExit(f"colormap of {image} reads back as {cmap.shape}")
    return f"{image.name}: png16 equals numpy's levels of the npy; colormap {cmap.shape[1]}x{cmap.shape[0]} opens"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default="target/release/aquadepth")
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--frames", type=int, default=15)
    ap.add_argument("--only", choices=["decode", "encode"])
    args = ap.parse_args()
    data = Path(args.data)

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.only != "encode":
            print("| frame | format | bytes | Pillow decode ms | aquadepth decode ms | aquadepth / Pillow |")
            print("|---|---|---:|---:|---:|---:|")
            for size, rel in SIZES:
                frames = args.frames if size != "3840x2160" else max(3, args.frames // 3)
                for fmt, path in transcode(data / rel, tmp).items():
                    pil = pillow_decode_ms(path, frames)
                    ours = bench_depth(
                        args.bin, path, frames, "--enhance", "none", "--refine", "none", "--format", "npy"
                    )["decode_ms"]
                    pil2 = pillow_decode_ms(path, frames)  # again after ours: drift check
                    base = (pil + pil2) / 2
                    print(
                        f"| {size} | {fmt} | {path.stat().st_size} | {base:.2f} | {ours:.2f} | {ours / base:.2f} |"
                    )
                    sys.stdout.flush()
            print()
        if args.only != "decode":
            print("| frame | format | bytes | encode ms | enhance+infer+postprocess ms | encode / work |")
            print("|---|---|---:|---:|---:|---:|")
            for size, rel in SIZES:
                frames = args.frames if size != "3840x2160" else max(3, args.frames // 3)
                src = transcode(data / rel, tmp)["png"]
                for fmt in DEPTH_FORMATS:
                    r = bench_depth(args.bin, src, frames, "--format", fmt)
                    work = r["enhance_ms"] + r["infer_ms"] + r["postprocess_ms"]
                    print(
                        f"| {size} | {fmt} | {r.get('bytes', '')} | {r['encode_ms']:.2f} | {work:.2f} | "
                        f"{r['encode_ms'] / work:.2f} |"
                    )
                    sys.stdout.flush()
            print()
            for size, rel in SIZES:
                print("read-back:", check_readback(args.bin, transcode(data / rel, tmp)["png"], tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
