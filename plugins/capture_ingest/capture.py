"""Read and validate a capture directory (DESIGN.md section 8) -- never ``groundtruth/``.

:func:`open_capture` checks the layout up front (capture.json, intrinsic.json, labels.json,
colour/depth frames: presence, sizes, decodability) and raises a one-line
:class:`hoconv.errors.InputError` for anything that would make a wrong package. Isolated bad frames
(a missing, corrupt or wrongly sized PNG whose neighbours are fine) are skipped with a warning;
frame 0 (the labelled initialisation), runs of bad frames or more than 5 % bad frames are errors.

The check decodes every frame (on as many threads as there are cores: Pillow decodes without
the GIL) and keeps the decoded frames in memory while they fit in ``HOCONV_FRAME_CACHE_MB``
(default 2048 MB), so training does not read and decode them a second time.

World frame: ``capture.json``'s ``camera_pose`` (world-from-camera, OpenCV axes) when present,
else the camera frame itself.
"""
from __future__ import annotations

import json
import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from hoconv.errors import InputError

LABEL_SIGMA = 0.002   # m per coordinate: a labeller's error when labels.json gives no 'labeller_error_m'


class CaptureWarning(UserWarning):
    """An isolated bad frame was skipped."""


def _json(path: Path, what: str) -> dict:
    if not path.is_file():
        raise InputError(f"capture has no {path.name} ({what})", path.parent)
    try:
        d = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise InputError(f"{path.name} is not valid JSON: {e}", path.parent) from None
    if not isinstance(d, dict):
        raise InputError(f"{path.name} is not a JSON object", path.parent)
    return d


@dataclass
class Capture:
    """A validated capture. ``frames`` are the usable frame indices (bad isolated frames removed)."""

    root: Path
    meta: dict
    width: int
    height: int
    K: np.ndarray               # (3, 3)
    camera_pose: np.ndarray     # (4, 4) world-from-camera
    fps: float
    n_frames: int
    frames: list
    labels: dict
    skipped: list = field(default_factory=list)
    depth_scale: float = 1000.0
    cache: dict = field(default_factory=dict, repr=False)   # (kind, frame) -> decoded array

    @property
    def object_id(self) -> str:
        return str(self.meta.get("object", ""))

    @property
    def hand_model(self) -> dict | None:
        return self.meta.get("hand_model")

    @property
    def label_sigma(self) -> float:
        """The labeller's error per coordinate (m): labels.json ``labeller_error_m`` (checked by
        :func:`open_capture`), else :data:`LABEL_SIGMA`."""
        return float(self.labels.get("labeller_error_m") or LABEL_SIGMA)

    def color(self, i: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        a = self.cache.get(("color", i))
        return a if a is not None else _read(self.root / "color" / f"{i:06d}.png", "RGB")

    def depth(self, i: int) -> np.ndarray:
        """(H, W) float32 depth in metres, 0 = no measurement."""
        a = self.cache.get(("depth", i))
        a = a if a is not None else _read(self.root / "depth" / f"{i:06d}.png", "I")
        return a.astype(np.float32) / np.float32(self.depth_scale)

    def rays(self) -> np.ndarray:
        """(H, W, 3) camera-frame ray directions with z = 1."""
        if getattr(self, "_rays", None) is None:
            u, v = np.meshgrid(np.arange(self.width, dtype=np.float32), np.arange(self.height, dtype=np.float32))
            K = self.K
            self._rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
        return self._rays

    def to_world(self, pts_cam: np.ndarray) -> np.ndarray:
        P = self.camera_pose
        x, y, z = pts_cam[:, 0], pts_cam[:, 1], pts_cam[:, 2]
        return np.stack([P[r, 0] * x + P[r, 1] * y + P[r, 2] * z + P[r, 3] for r in range(3)], -1)

    def backproject(self, depth: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(world points (N, 3) float64, flat pixel indices (N,)) of valid depth (inside ``mask``)."""
        ok = depth > 0
        if mask is not None:
            ok &= mask
        idx = np.flatnonzero(ok)
        r = self.rays().reshape(-1, 3)[idx]
        pc = r * depth.reshape(-1)[idx, None]
        return self.to_world(pc.astype(np.float64)), idx

    def project(self, pts_world: np.ndarray) -> np.ndarray:
        """(N, 3) (u, v, z_camera) of world points."""
        inv = np.linalg.inv(self.camera_pose)
        c = pts_world @ inv[:3, :3].T + inv[:3, 3]
        z = np.maximum(c[:, 2], 1e-6)
        return np.stack([self.K[0, 0] * c[:, 0] / z + self.K[0, 2], self.K[1, 1] * c[:, 1] / z + self.K[1, 2], c[:, 2]], -1)

    def label_frames(self) -> list[dict]:
        """Labelled frames with ``joints_world (26, 3)``, sorted by frame."""
        out = []
        for f in self.labels.get("frames", []):
            j = np.asarray(f["joints_camera"], dtype=np.float64)
            out.append({"frame": int(f["frame"]), "joints_world": self.to_world(j),
                        "joints_pixel": np.asarray(f.get("joints_pixel") or self.project(self.to_world(j))[:, :2])})
        return sorted(out, key=lambda d: d["frame"])


def _array(im, mode: str) -> np.ndarray:
    """An opened image as (H, W, 3) uint8 (``mode`` "RGB") or (H, W) uint16 (depth)."""
    if mode == "RGB":
        return np.asarray(im.convert("RGB"))
    a = np.asarray(im)
    if a.dtype != np.uint16:
        a = a.astype(np.uint16) if a.dtype.kind in "iu" else np.asarray(im.convert("I")).astype(np.uint16)
    return a


def _read(path: Path, mode: str) -> np.ndarray:
    with Image.open(path) as im:
        return _array(im, mode)


def _check_png(path: Path, w: int, h: int, kind: str) -> tuple[str | None, np.ndarray | None]:
    """(None, the decoded frame) if the PNG is fine, else (a short reason, None)."""
    if not path.is_file():
        return "missing", None
    try:
        with Image.open(path) as im:
            im.load()
            if im.size != (w, h):
                return f"size {im.size[0]}x{im.size[1]} is not the intrinsics' {w}x{h}", None
            if kind == "depth" and im.mode not in ("I;16", "I;16B", "I;16L", "I"):
                return f"is not a 16-bit depth image (mode {im.mode})", None
            if kind == "color" and im.mode not in ("RGB", "RGBA"):
                return f"is not an 8-bit RGB image (mode {im.mode})", None
            return None, _array(im, "RGB" if kind == "color" else "I")
    except Exception as e:  # PIL raises many types for broken files
        return f"cannot be decoded ({type(e).__name__})", None


def _cache_budget() -> int:
    """Bytes of decoded frames a capture may keep in memory (``HOCONV_FRAME_CACHE_MB``)."""
    try:
        return int(float(os.environ.get("HOCONV_FRAME_CACHE_MB", "2048")) * 2 ** 20)
    except ValueError:
        return 2048 * 2 ** 20


def open_capture(path, *, check_frames: bool = True) -> Capture:
    root = Path(path)
    if not root.is_dir():
        raise InputError("capture is not a directory", root)
    meta = _json(root / "capture.json", "fps, frames, sensor")
    intr = _json(root / "intrinsic.json", "camera intrinsics")
    if not (root / "labels.json").is_file():
        raise InputError("capture has no labels.json: the tracker needs the hand labelled in the first frame "
                         "(labels.json 'frames': [{frame: 0, joints_camera: 26x3}])", root)
    labels = _json(root / "labels.json", "hand labels")
    try:
        w, h = int(intr["width"]), int(intr["height"])
        K = np.asarray(intr["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T
        n = int(meta["frames"])
        fps = float(meta["fps"])
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"capture.json/intrinsic.json lack a field or hold a bad value ({e})", root) from None
    if w < 8 or h < 8 or K[0, 0] <= 0 or K[1, 1] <= 0 or n < 1 or fps <= 0:
        raise InputError(f"impossible capture parameters (size {w}x{h}, fx {K[0, 0]}, frames {n}, fps {fps})", root)
    pose = np.asarray(meta.get("camera_pose", np.eye(4)), dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise InputError("capture.json camera_pose is not a 4x4 matrix", root)
    err = labels.get("labeller_error_m")
    if err is not None and (isinstance(err, bool) or not isinstance(err, (int, float)) or not 0 < err < 0.05):
        raise InputError(f"labels.json labeller_error_m must be a positive number of metres below 0.05 (got {err!r})", root)
    lf = labels.get("frames") or []
    if not lf:
        raise InputError("labels.json labels no frame: the tracker needs the hand labelled in the first frame", root)
    for f in lf:
        try:
            j = np.asarray(f["joints_camera"], dtype=np.float64)
            fr = int(f["frame"])
        except (KeyError, TypeError, ValueError):
            raise InputError("labels.json: each labelled frame needs 'frame' and 'joints_camera' (26x3)", root) from None
        if j.shape != (26, 3) or not np.all(np.isfinite(j)):
            raise InputError(f"labels.json frame {fr}: joints_camera must be 26x3 finite numbers", root)
        if not 0 <= fr < n:
            raise InputError(f"labels.json labels frame {fr}, outside the capture's {n} frames", root)
    if min(int(f["frame"]) for f in lf) != 0:
        raise InputError("labels.json does not label frame 0 (the tracker is initialised there)", root)
    cap = Capture(root, meta, w, h, K, pose, fps, n, list(range(n)), labels,
                  depth_scale=float(meta.get("depth_scale", 1000.0)))
    if check_frames:
        for d in ("color", "depth"):
            if not (root / d).is_dir():
                raise InputError(f"capture has no {d}/ folder", root)
        bad = {}
        keep = n * w * h * 5 <= _cache_budget()  # 3 bytes of colour + 2 of depth per pixel
        jobs = [(i, kind) for i in range(n) for kind in ("color", "depth")]
        with ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1))) as pool:
            results = pool.map(lambda job: _check_png(root / job[1] / f"{job[0]:06d}.png", w, h, job[1]), jobs)
            for (i, kind), (why, arr) in zip(jobs, results):
                if why:
                    bad.setdefault(i, f"{kind}/{i:06d}.png {why}")
                elif keep:
                    cap.cache[(kind, i)] = arr
        extra = sorted(p.name for p in (root / "depth").glob("*.png") if not p.stem.isdigit() or int(p.stem) >= n)
        if extra:
            raise InputError(f"depth/ holds {len(extra)} frames beyond capture.json's {n} frames "
                             f"(first {extra[0]}): frame count mismatch", root)
        if bad:
            first = min(bad)
            if 0 in bad:
                raise InputError(f"frame 0 is unusable ({bad[0]}); it is the labelled first frame", root)
            run = [i for i in bad if i + 1 in bad]
            if run:
                raise InputError(f"consecutive bad frames from {run[0]} ({bad[run[0]]}); "
                                 f"{len(bad)} bad frames in all", root)
            if len(bad) > max(1, 0.05 * n):
                raise InputError(f"{len(bad)} of {n} frames are bad (first: {bad[first]})", root)
            labelled = {int(f["frame"]) for f in lf}
            for i, why in sorted(bad.items()):
                if i in labelled:
                    raise InputError(f"labelled frame {i} is unusable ({why})", root)
                warnings.warn(f"{root}: skipping frame {i}: {why}", CaptureWarning, stacklevel=2)
            cap.frames = [i for i in range(n) if i not in bad]
            cap.skipped = sorted(bad)
    return cap
