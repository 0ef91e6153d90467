"""manifest.toml beside model.onnx, in the fields aquadepth's engine reads (src/engine/manifest.rs).

Provenance (source weights, optimisation, measured deviation) goes into TOML comments so the
engine's parser sees only the fields it knows.
"""

from __future__ import annotations

import os

from .model import MAX_VAL, MIN_VAL


def _q(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def write_manifest(
    folder: str,
    *,
    name: str,
    space: str,
    input_size: tuple[int, int],
    notes: list[str],
    file: str = "model.onnx",
) -> str:
    w, h = input_size
    lines = [f"# {n}" for n in notes]
    lines += [
        f"name = {_q(name)}",
        f"file = {_q(file)}",
        'input = "image"',
        'output = "depth"',
        f"input_space = {_q(space)}",
        f"input_size = [{w}, {h}]",
        f"output_size = [{w // 2}, {h // 2}]",
        f"value_range = [{MIN_VAL}, {MAX_VAL:.1f}]",
        'convention = "inverse-relative"',
        "dynamic_batch = true",
    ]
    path = os.path.join(folder, "manifest.toml")
    with open(path, "w", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")
    return path
