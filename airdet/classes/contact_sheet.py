"""A contact sheet of a bank's classes: a row per class, its support crops with their boxes. The first thing to
look at when a class misfires (``airdet classes show``, the console's ``GET /classes/{name}/sheet``)."""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from ..images import atomic_write_bytes
from .entries import BankEntry


# The largest sheet drawn: a bank may hold thousands of classes of hundreds of shots, and the sheet is a picture for
# a person (the console serves it without a token on loopback): the first rows and columns are drawn, the rest said.
MAX_ROWS = 100
MAX_COLS = 20


def contact_sheet(entries: list[BankEntry], out: str | Path, thumb: int = 128, title: str = "") -> Path:
    """One PNG: a row per class (its name, then each support crop with its box in green), at most ``MAX_ROWS``
    classes of ``MAX_COLS`` crops (the rest counted in the title). Written atomically."""
    if not entries:
        raise ValueError("the bank is empty: nothing to draw")
    if len(entries) > MAX_ROWS:
        title = f"{title} (the first {MAX_ROWS} of {len(entries)} classes)".strip()
        entries = entries[:MAX_ROWS]
    thumb = max(16, min(int(thumb), 256))
    cols = min(max(e.shots for e in entries), MAX_COLS)
    label_w, pad, head = 180, 6, 24 if title else 0
    sheet = Image.new("RGB", (label_w + cols * (thumb + pad) + pad, head + len(entries) * (thumb + pad) + pad),
                      (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    if title:
        draw.text((pad, 6), title, fill=(0, 0, 0))
    for r, e in enumerate(entries):
        y = head + pad + r * (thumb + pad)
        draw.text((pad, y + thumb // 2 - 12), e.name[:28], fill=(0, 0, 0))
        draw.text((pad, y + thumb // 2 + 2), f"{e.shots} shot{'s' if e.shots > 1 else ''}", fill=(90, 90, 90))
        if e.supports is None:
            draw.text((label_w, y + thumb // 2 - 6), "(no crops stored: an older bank file)",
                      fill=(160, 0, 0))
            continue
        for k, (crop, box) in enumerate(zip(e.supports.crops[:cols], e.supports.boxes[:cols])):
            img = Image.fromarray(np.asarray(crop)).resize((thumb, thumb), Image.BILINEAR)
            s = thumb / crop.shape[0]
            ImageDraw.Draw(img).rectangle([float(v) * s for v in box], outline=(0, 200, 0), width=2)
            sheet.paste(img, (label_w + k * (thumb + pad), y))
    buf = io.BytesIO()
    sheet.save(buf, format="PNG")
    atomic_write_bytes(out, buf.getvalue())
    return Path(out)


