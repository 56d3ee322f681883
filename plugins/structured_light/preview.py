"""Capture preview: a sheet of depth (false colour, holes black) + colour frames of a capture."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from hoconv.errors import InputError


def false_color(depth_mm: np.ndarray, near_mm: float, far_mm: float) -> np.ndarray:
    """(H, W) uint16 mm -> (H, W, 3) uint8 turbo-like ramp (near red .. far blue), 0 -> black."""
    d = depth_mm.astype(np.float32)
    t = np.clip((d - near_mm) / max(far_mm - near_mm, 1.0), 0, 1)
    # a compact piecewise-linear jet: red (near) -> yellow -> green -> cyan -> blue (far)
    knots = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    cols = np.array([[230, 30, 30], [240, 220, 40], [40, 200, 60], [40, 200, 230], [40, 50, 200]], float)
    rgb = np.stack([np.interp(t, knots, cols[:, c]) for c in range(3)], -1)
    rgb[depth_mm == 0] = 0
    return rgb.astype(np.uint8)


def capture_sheet(capture_dir, out_png, *, frames: int = 4, scale: float = 0.5):
    cap = Path(capture_dir)
    try:
        meta = json.loads((cap / "capture.json").read_text())
    except (OSError, ValueError):
        raise InputError("not a capture directory (no readable capture.json)", cap)
    n = int(meta["frames"])
    idx = sorted(set(np.linspace(0, n - 1, max(1, min(frames, n))).round().astype(int).tolist()))
    images, labels = [], []
    for i in idx:
        depth = np.asarray(Image.open(cap / "depth" / f"{i:06d}.png")).astype(np.uint16)
        color = np.asarray(Image.open(cap / "color" / f"{i:06d}.png").convert("RGB"))
        ok = depth[depth > 0]
        near, far = (np.percentile(ok, 1), np.percentile(ok, 99)) if ok.size else (400, 3500)
        w, h = int(depth.shape[1] * scale), int(depth.shape[0] * scale)
        images += [Image.fromarray(false_color(depth, near, far)).resize((w, h), Image.NEAREST),
                   Image.fromarray(color).resize((w, h), Image.BILINEAR)]
        holes = 100.0 * float(np.mean(depth == 0))
        labels += [f"#{i} depth {near/1000:.2f}-{far/1000:.2f} m, holes {holes:.0f}%", f"#{i} colour"]
    try:
        from hoconv_plugins.preview.render import contact_sheet
    except ImportError:  # pragma: no cover - the preview plugin is optional
        contact_sheet = _sheet
    title = f"{meta.get('object')} / {meta.get('demo')}  seed {meta.get('seed')}  noise {meta.get('noise')}  ({n} frames)"
    sheet = contact_sheet(images, labels, title, columns=4)
    sheet.save(out_png, format="PNG")
    return out_png


def _sheet(images, labels, title, columns=4):
    w = max(i.width for i in images)
    h = max(i.height for i in images)
    rows = (len(images) + columns - 1) // columns
    out = Image.new("RGB", (columns * w, rows * h), (255, 255, 255))
    for k, im in enumerate(images):
        out.paste(im, ((k % columns) * w, (k // columns) * h))
    return out
