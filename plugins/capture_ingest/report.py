"""Stage 6: ``--report DIR`` -- the paper's figures as PNG (drawn with PIL/numpy) + JSON.

* ``distance_matrix.png`` -- Fig. 4: the distance matrix of equation (1) (dark = similar) with the
  standard deviation of its columns underneath;
* ``pca_projection.png`` -- Fig. 6: the hand poses projected on the first principal component,
  the hand transition intervals (shaded) and the object transition midpoints (red lines);
* ``state_signal.png`` -- the per-frame articulation value (or displacement) with the states;
* ``report.json`` -- every stage's figures.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw


def _plot(values: np.ndarray, size=(640, 160), colour=(20, 20, 160), spans=(), lines=(), title="") -> Image.Image:
    W, H = size
    im = Image.new("RGB", size, (255, 255, 255))
    d = ImageDraw.Draw(im)
    v = np.asarray(values, float)
    n = len(v)
    if n == 0:
        return im
    lo, hi = float(np.min(v)), float(np.max(v))
    hi = hi if hi > lo else lo + 1
    X = lambda t: 30 + (W - 40) * t / max(n - 1, 1)  # noqa: E731
    Y = lambda y: H - 20 - (H - 40) * (y - lo) / (hi - lo)  # noqa: E731
    for a, b in spans:
        d.rectangle([X(a), 20, X(b), H - 20], fill=(255, 225, 170))
    for m in lines:
        d.line([X(m), 20, X(m), H - 20], fill=(220, 30, 30), width=2)
    d.rectangle([30, 20, W - 10, H - 20], outline=(0, 0, 0))
    d.line([(X(t), Y(y)) for t, y in enumerate(v)], fill=colour, width=2)
    d.text((34, 4), f"{title}  [{lo:.4g} .. {hi:.4g}]", fill=(0, 0, 0))
    d.text((30, H - 16), "0", fill=(0, 0, 0))
    d.text((W - 40, H - 16), str(n - 1), fill=(0, 0, 0))
    return im


def distance_figure(D: np.ndarray, cstd: np.ndarray, size: int = 480) -> Image.Image:
    Dn = D / max(float(D.max()), 1e-12)
    g = (255 * Dn).astype(np.uint8)
    mat = Image.fromarray(g, "L").resize((size, size), Image.NEAREST).convert("RGB")
    std = _plot(cstd, (size, 140), title="std of columns (Fig. 4b)")
    out = Image.new("RGB", (size, size + 160), (255, 255, 255))
    out.paste(mat, (0, 0))
    out.paste(std, (0, size + 20))
    ImageDraw.Draw(out).text((4, size + 4), "distance matrix, eq. (1) (dark = similar)", fill=(0, 0, 0))
    return out


def write_report(out_dir, report: dict, D, cstd, proj, seg, hints, frames, fps, signal) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    distance_figure(D, cstd).save(out / "distance_matrix.png")
    spans = [(h["start_frame"], h["end_frame"]) for hs in hints for h in hs]
    fidx = {int(f): k for k, f in enumerate(frames)}
    lines = [float(np.interp(t["midpoint"], frames, np.arange(len(frames)))) for t in seg["transitions"]]
    _plot(proj[:, 0], (720, 220), spans=spans, lines=lines,
          title="hand poses on the 1st principal component (Fig. 6); shaded: hand intervals, red: object midpoints"
          ).save(out / "pca_projection.png")
    _plot(signal, (720, 180), colour=(0, 120, 0), lines=lines, title="object state signal").save(out / "state_signal.png")
    (out / "report.json").write_text(json.dumps(report, indent=1, default=_js) + "\n")
    del fidx
    return out


def _js(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    return str(o)
