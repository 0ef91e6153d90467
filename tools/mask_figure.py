#!/usr/bin/env python3
"""Rebuild docs/mask-refine-usod10k.jpg: the two refinements side by side on USOD10K samples.

Columns: the frame, its salient-object mask (as USOD10K ships it), the prior's depth with
`refine=guided` (the image's I channel as guide) and with `refine=mask` (the UDepth authors'
mask-guided filter), both as `aquadepth depth --format colormap` writes them. The frames are
read from ../shared/data at run time (they are not part of the repository).

Usage: tools/mask_figure.py --aquadepth target/release/aquadepth \
           --usod ../shared/data/usod10k-samples -o docs/mask-refine-usod10k.jpg
Needs pillow.
"""

import argparse
import subprocess
import tempfile
from pathlib import Path

from PIL import Image

from contact_sheet import contact_sheet

FRAMES = ("00002", "00042", "00082")
COLUMNS = ("frame", "mask", "depth, refine=guided", "depth, refine=mask")
W, H = 320, 240


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--aquadepth", required=True)
    ap.add_argument("--usod", required=True)
    ap.add_argument("-o", "--output", required=True)
    args = ap.parse_args()
    d = Path(args.usod)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for stem in FRAMES:
            img, mask = d / "images" / f"{stem}.png", d / "masks" / f"{stem}.png"
            tiles = [Image.open(img).convert("RGB"), Image.open(mask).convert("RGB")]
            for i, extra in enumerate([["--refine", "guided"], ["--refine", "mask", "--mask", str(mask)]]):
                out = Path(tmp, f"{stem}-{i}.png")
                subprocess.run([args.aquadepth, "depth", str(img), "-o", str(out), "--format", "colormap",
                                *extra], check=True, stderr=subprocess.DEVNULL)
                tiles.append(Image.open(out).convert("RGB"))
            rows.append(tiles)
    contact_sheet(COLUMNS, rows, W, H).save(args.output, quality=82)


if __name__ == "__main__":
    main()
