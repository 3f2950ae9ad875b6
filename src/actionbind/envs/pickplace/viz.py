"""A PNG of one pick-and-place observation for people to look at (Pillow only).

Top row: side views A and B with every object's crop box outlined in its colour (dashed where the box
came from the occlusion fallback), the heightmap (white = 10 cm), and the in-hand views while holding.
Bottom row: per object the two 18 x 18 crops as stored (a held cube shows its in-hand views).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from actionbind.envs.pickplace import config as C
from actionbind.envs.pickplace.observe import Observation


def _rgb255(k: int) -> tuple[int, int, int]:
    r, g, b, _ = C.COLORS["distinct"][k]
    return int(r * 255), int(g * 255), int(b * 255)


def render_png(obs: Observation, path: str | Path, heightmap: np.ndarray | None = None, scale: int = 3,
               title: str = "") -> Path:
    """Write ``obs`` (and an optional [90, 90] heightmap in metres) to ``path``; returns the path."""
    n = C.IMAGE_SIZE * scale
    tiles = []
    for v in range(2):
        im = Image.fromarray(obs.views[v]).resize((n, n), Image.NEAREST)
        draw = ImageDraw.Draw(im)
        for k in range(C.NUM_CUBES):
            if obs.held[k]:
                continue
            r0, c0, r1, c1 = (int(b) * scale for b in obs.boxes[k, v])
            if r1 <= r0:
                continue
            width = 1 if obs.fallback[k, v] else 2
            draw.rectangle((c0, r0, c1 - 1, r1 - 1), outline=_rgb255(k), width=width)
        draw.text((4, 4), "view A" if v == 0 else "view B", fill=(0, 0, 0))
        tiles.append(im)
    if heightmap is not None:
        hm = np.clip(np.asarray(heightmap) / 0.10 * 255, 0, 255).astype(np.uint8)
        im = Image.fromarray(hm).resize((n, n), Image.NEAREST).convert("RGB")
        ImageDraw.Draw(im).text((4, 4), "heightmap (rows x, cols y)", fill=(255, 0, 0))
        tiles.append(im)
    if obs.inhand is not None:
        for v, name in enumerate(("in-hand front", "in-hand side")):
            im = Image.fromarray(obs.inhand[v]).resize((n // 2, n // 2), Image.NEAREST)
            ImageDraw.Draw(im).text((4, 4), name, fill=(0, 0, 0))
            tiles.append(im)

    cs = 5 * C.CROP_SIZE                    # a crop shown at 90 x 90
    cell_w = 2 * cs + 10
    top_h = 16 if title else 0
    width = max(sum(t.width for t in tiles) + 4 * len(tiles), C.NUM_CUBES * cell_w)
    canvas = Image.new("RGB", (width, top_h + n + 24 + cs + 4), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    if title:
        draw.text((4, 2), title, fill=(0, 0, 0))
    x = 0
    for t in tiles:
        canvas.paste(t, (x, top_h))
        x += t.width + 4
    y = top_h + n + 4
    for k in range(C.NUM_CUBES):
        label = f"{k} {C.COLOR_NAMES[k]}" + (" (held)" if obs.held[k] else "")
        draw.text((k * cell_w + 2, y), label, fill=_rgb255(k))
        for v in range(2):
            crop = np.transpose(obs.crops[k, v], (1, 2, 0))
            canvas.paste(Image.fromarray(crop).resize((cs, cs), Image.NEAREST), (k * cell_w + v * (cs + 2), y + 16))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(path)
    return path
