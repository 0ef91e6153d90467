"""A titled grid of equally sized tiles: the layout of the docs/ figures
(tools/seathru_figure.py, tools/mask_figure.py)."""

from PIL import Image, ImageDraw


def contact_sheet(titles, rows, w, h):
    """One row per list of PIL images in `rows`, each tile resized to w x h under `titles`."""
    sheet = Image.new("RGB", (w * len(titles), h * len(rows) + 18), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for k, title in enumerate(titles):
        draw.text((w * k + 6, 3), title, fill=(0, 0, 0))
    for row, tiles in enumerate(rows):
        for k, tile in enumerate(tiles):
            sheet.paste(tile.convert("RGB").resize((w, h), Image.LANCZOS), (w * k, 18 + h * row))
    return sheet
