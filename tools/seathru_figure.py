#!/usr/bin/env python3
"""Rebuild docs/seathru-flsea.jpg: FLSea dev frames as they are and as aquadepth restores them.

Columns: the raw frame, `fusion`, `ancuti2018`, `seathru` from the frame's measured depth map and
`seathru` from its SLAM-like range points (320x240 frame). Every restored column is the output
of `aquadepth enhance`; the raw column is the camera frame, downscaled. The frames are read from
../shared/data at run time (they are not part of the repository).

Usage: tools/seathru_figure.py --aquadepth target/release/aquadepth \
           --flsea ../shared/data/flsea-dev -o docs/seathru-flsea.jpg
Needs pillow.
"""

import argparse
import subprocess
import tempfile
from pathlib import Path

from PIL import Image

from contact_sheet import contact_sheet

FRAMES = ("0000", "0005", "0010")
COLUMNS = ("raw", "fusion", "ancuti2018", "seathru (depth map)", "seathru (points)")
W, H = 320, 201


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--aquadepth", required=True)
    ap.add_argument("--flsea", required=True)
    ap.add_argument("-o", "--output", required=True)
    args = ap.parse_args()
    d = Path(args.flsea)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for stem in FRAMES:
            rgb = d / "rgb" / f"{stem}.tiff"
            runs = [
                ["--method", "fusion"],
                ["--method", "ancuti2018"],
                ["--method", "seathru", "--depth", str(d / "depth" / f"{stem}_depth.tif")],
                ["--method", "seathru", "--points", str(d / "features" / f"{stem}_features.csv"),
                 "--points-frame", "320x240"],
            ]
            tiles = [Image.open(rgb).convert("RGB")]
            for i, extra in enumerate(runs):
                out = Path(tmp, f"{stem}-{i}.png")
                subprocess.run([args.aquadepth, "enhance", str(rgb), "-o", str(out), *extra], check=True)
                tiles.append(Image.open(out).convert("RGB"))
            rows.append(tiles)
    contact_sheet(COLUMNS, rows, W, H).save(args.output, quality=82)


if __name__ == "__main__":
    main()
