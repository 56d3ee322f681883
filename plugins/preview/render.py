"""A small, deterministic ray-cast renderer for previews and contact sheets.

Nothing here knows about glTF: callers hand in plain triangle meshes (:class:`Mesh`) per frame, a
:class:`Camera` (or one per frame) and a frame size, and get ``uint8`` RGB images (optionally with
depth) back; :func:`contact_sheet` lays images out in a labelled grid. The glTF preview
(:mod:`hoconv_plugins.preview.gltf_scene`) and the capture previews build on these.

Conventions
    * Colours given to the renderer are **linear** RGB in [0, 1] (glTF's ``baseColorFactor`` is
      linear); images come back sRGB encoded. Background colours are sRGB ``uint8`` triples.
    * Cameras use OpenCV axes: ``pose`` is the 4x4 world-from-camera matrix with camera x to the
      right, y down and z forward (the viewing direction). Pixel ``(u, v)`` is sampled at its
      centre ``(u + 0.5, v + 0.5)``; intrinsics ``K`` use that continuous convention (so a centred
      camera has ``cx = W / 2``).
    * Depth is the z distance along the camera's forward axis (not the ray length), ``inf`` where
      no triangle was hit. The optional ground plane is not part of the depth.

Rendering uses Open3D's ``RaycastingScene`` (Embree): one scene per frame, one primary ray per
pixel (times ``supersample``\\ :sup:`2`), Lambert shading with a camera-relative key light, a
little ambient and a weak head-light fill; triangles are two-sided. Output is a pure function of
the inputs (no timestamps, no randomness).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = [
    "Mesh", "Camera", "Framing", "Ground", "render_frame", "render_frames", "contact_sheet",
    "colorize_depth", "srgb_encode", "srgb_decode", "BACKGROUND",
]

#: default background, sRGB uint8 (a neutral light grey)
BACKGROUND = (214, 215, 218)


# ---------------------------------------------------------------------------------------------
# colour helpers
# ---------------------------------------------------------------------------------------------
def srgb_encode(linear) -> np.ndarray:
    """Linear [0, 1] -> sRGB [0, 1] (the standard piecewise curve), clipped."""
    c = np.clip(np.asarray(linear, dtype=np.float32), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * np.power(c, 1.0 / 2.4) - 0.055).astype(np.float32)


def srgb_decode(srgb) -> np.ndarray:
    """sRGB [0, 1] -> linear [0, 1]."""
    c = np.clip(np.asarray(srgb, dtype=np.float32), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, np.power((c + 0.055) / 1.055, 2.4)).astype(np.float32)


def _to_uint8(srgb01: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(srgb01 * 255.0), 0, 255).astype(np.uint8)


def colorize_depth(depth, near: float | None = None, far: float | None = None,
                   background=BACKGROUND) -> np.ndarray:
    """(H, W) depth -> (H, W, 3) uint8 grey image: near is bright, far is dark, ``inf``/NaN (no
    hit) is ``background``. ``near``/``far`` default to the finite depth range."""
    d = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(d)
    out = np.empty(d.shape + (3,), dtype=np.uint8)
    out[...] = np.asarray(background, dtype=np.uint8)
    if ok.any():
        lo = float(d[ok].min()) if near is None else float(near)
        hi = float(d[ok].max()) if far is None else float(far)
        span = hi - lo if hi > lo else 1.0
        g = 1.0 - np.clip((d[ok] - lo) / span, 0.0, 1.0)
        v = np.rint(40.0 + 215.0 * g).astype(np.uint8)
        out[ok] = v[:, None]
    return out


# ---------------------------------------------------------------------------------------------
# inputs
# ---------------------------------------------------------------------------------------------
@dataclass
class Mesh:
    """A triangle mesh to render.

    ``vertices`` (V, 3) world positions; ``triangles`` (F, 3) vertex indices; ``color`` linear RGB,
    either one (3,) colour or one per triangle (F, 3); ``vertex_colors`` optional (V, 3) linear RGB,
    interpolated over each triangle and multiplied with ``color``.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    color: np.ndarray | Sequence[float] = (0.8, 0.8, 0.8)
    vertex_colors: np.ndarray | None = None

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.triangles = np.asarray(self.triangles, dtype=np.int64).reshape(-1, 3)
        c = np.asarray(self.color, dtype=np.float32)
        if c.ndim == 1:
            c = c[:3]
        elif c.shape != (len(self.triangles), 3):
            c = c.reshape(-1, c.shape[-1])[:, :3]
            if len(c) != len(self.triangles):
                raise ValueError(f"Mesh.color has {len(c)} rows for {len(self.triangles)} triangles")
        self.color = c
        if self.vertex_colors is not None:
            vc = np.asarray(self.vertex_colors, dtype=np.float32).reshape(len(self.vertices), -1)[:, :3]
            self.vertex_colors = vc
        if len(self.triangles) and (self.triangles.min() < 0 or self.triangles.max() >= len(self.vertices)):
            raise ValueError(f"Mesh.triangles refer to vertex {int(self.triangles.max())} of "
                             f"{len(self.vertices)}")


@dataclass(frozen=True)
class Camera:
    """A pinhole camera. ``pose``: 4x4 world-from-camera (OpenCV axes: x right, y down, z
    forward). Intrinsics: ``K`` (3x3, pixels, for ``K_size``) if given, else from the vertical
    field of view ``fov_y`` (degrees) with square pixels and a centred principal point."""

    pose: np.ndarray
    fov_y: float = 35.0
    K: np.ndarray | None = None
    K_size: tuple[int, int] | None = None

    @classmethod
    def look_at(cls, eye, target, up=(0.0, 1.0, 0.0), fov_y: float = 35.0) -> "Camera":
        eye = np.asarray(eye, dtype=np.float64)
        fwd = np.asarray(target, dtype=np.float64) - eye
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, np.asarray(up, dtype=np.float64))
        if np.linalg.norm(right) < 1e-9:  # looking along up: pick any right vector
            right = np.cross(fwd, [1.0, 0.0, 0.0] if abs(fwd[0]) < 0.9 else [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        pose = np.eye(4)
        pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, fwd, eye
        return cls(pose=pose, fov_y=float(fov_y))

    @classmethod
    def from_intrinsics(cls, K, size, pose=None) -> "Camera":
        """A camera with pixel intrinsics ``K`` valid for image ``size`` (w, h); ``pose`` defaults
        to the identity (the camera frame is the world frame)."""
        return cls(pose=np.eye(4) if pose is None else np.asarray(pose, dtype=np.float64),
                   K=np.asarray(K, dtype=np.float64), K_size=(int(size[0]), int(size[1])))

    @property
    def eye(self) -> np.ndarray:
        return np.asarray(self.pose, dtype=np.float64)[:3, 3]

    @property
    def right(self) -> np.ndarray:
        return np.asarray(self.pose, dtype=np.float64)[:3, 0]

    @property
    def down(self) -> np.ndarray:
        return np.asarray(self.pose, dtype=np.float64)[:3, 1]

    @property
    def forward(self) -> np.ndarray:
        return np.asarray(self.pose, dtype=np.float64)[:3, 2]

    def intrinsics(self, size) -> np.ndarray:
        """3x3 K for an image of ``size`` (w, h)."""
        w, h = int(size[0]), int(size[1])
        if self.K is not None:
            K = np.array(self.K, dtype=np.float64)
            if self.K_size is not None and tuple(self.K_size) != (w, h):
                sx, sy = w / self.K_size[0], h / self.K_size[1]
                K[0] *= sx
                K[1] *= sy
                K[2] = (0.0, 0.0, 1.0)
            return K
        f = 0.5 * h / math.tan(math.radians(self.fov_y) / 2.0)
        return np.array([[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]])

    def ray_directions(self, size) -> np.ndarray:
        """(H, W, 3) world ray directions, scaled so that their camera-z component is 1 (then a
        hit distance is the depth)."""
        w, h = int(size[0]), int(size[1])
        K = self.intrinsics(size)
        u = (np.arange(w, dtype=np.float64) + 0.5 - K[0, 2]) / K[0, 0]
        v = (np.arange(h, dtype=np.float64) + 0.5 - K[1, 2]) / K[1, 1]
        d = np.empty((h, w, 3))
        d[..., 0] = u[None, :]
        d[..., 1] = v[:, None]
        d[..., 2] = 1.0
        R = np.asarray(self.pose, dtype=np.float64)[:3, :3]
        return d @ R.T

    def rays(self, size) -> np.ndarray:
        """(H, W, 6) float32 rays ``[origin, direction]`` for Open3D."""
        d = self.ray_directions(size)
        o = np.broadcast_to(self.eye, d.shape)
        return np.ascontiguousarray(np.concatenate([o, d], axis=-1), dtype=np.float32)


@dataclass(frozen=True)
class Ground:
    """A horizontal ground plane ``dot(p, up) == height`` that catches shadows; it fades into the
    background with distance from ``center`` (scale ``radius``)."""

    height: float
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 1.0
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    shade: float = 0.10     # how much darker than the background the ground is
    shadow: float = 0.40    # extra darkening in shadow


class Framing:
    """Accumulates points (e.g. every frame's vertices) and makes one fixed camera that sees all
    of them from a 3/4 view.

    The view direction (from the target to the eye) is ``front`` turned towards the right by
    ``azimuth`` degrees about ``up`` and raised by ``elevation`` degrees; glTF is +Y up, +Z front.
    Memory is O(1): only bounds and the four extreme projections the fit needs are kept.
    """

    def __init__(self, size, *, azimuth: float = 35.0, elevation: float = 22.0, fov_y: float = 35.0,
                 up=(0.0, 1.0, 0.0), front=(0.0, 0.0, 1.0)):
        self.size = (int(size[0]), int(size[1]))
        self.fov_y = float(fov_y)
        up = np.asarray(up, dtype=np.float64)
        up /= np.linalg.norm(up)
        front = np.asarray(front, dtype=np.float64)
        front = front - up * (front @ up)
        front /= np.linalg.norm(front)
        side = np.cross(up, front)  # +X for up +Y, front +Z
        az, el = math.radians(azimuth), math.radians(elevation)
        horiz = math.cos(az) * front + math.sin(az) * side
        back = math.cos(el) * horiz + math.sin(el) * up  # target -> eye
        self.up = up
        self.back = back / np.linalg.norm(back)
        self.right = np.cross(self.up, self.back)
        self.right /= np.linalg.norm(self.right)
        self.cam_up = np.cross(self.back, self.right)
        self.tan_v = math.tan(math.radians(self.fov_y) / 2.0)
        self.tan_h = self.tan_v * self.size[0] / self.size[1]
        # functionals whose maxima over the points decide the distance
        self._A = np.stack([self.right / self.tan_h + self.back, -self.right / self.tan_h + self.back,
                            self.cam_up / self.tan_v + self.back, -self.cam_up / self.tan_v + self.back])
        self._fmax = np.full(4, -np.inf)
        self.lo = np.full(3, np.inf)
        self.hi = np.full(3, -np.inf)

    def add(self, points) -> "Framing":
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        p = p[np.isfinite(p).all(axis=1)]
        if len(p):
            self.lo = np.minimum(self.lo, p.min(axis=0))
            self.hi = np.maximum(self.hi, p.max(axis=0))
            self._fmax = np.maximum(self._fmax, (p @ self._A.T).max(axis=0))
        return self

    @property
    def empty(self) -> bool:
        return not np.isfinite(self.lo).all()

    @property
    def center(self) -> np.ndarray:
        return np.zeros(3) if self.empty else (self.lo + self.hi) / 2.0

    @property
    def diagonal(self) -> float:
        return 0.0 if self.empty else float(np.linalg.norm(self.hi - self.lo))

    def camera(self, margin: float = 0.88) -> Camera:
        """The camera looking at the bounds' centre, as close as possible with every point inside
        ``margin`` of the frame."""
        target = self.center
        if self.empty:
            d = 1.0
        else:
            d = float(np.max(self._fmax - self._A @ target)) / margin
            extent = max(self.diagonal, 1e-6)
            d = max(d, 0.5 * extent / margin, 1e-3)
        eye = target + self.back * d
        return Camera.look_at(eye, target, up=self.up, fov_y=self.fov_y)

    def ground(self, **kw) -> Ground:
        """A ground plane just under the points (along ``up``)."""
        if self.empty:
            return Ground(height=0.0, up=tuple(self.up), **kw)
        corners = np.array([[x, y, z] for x in (self.lo[0], self.hi[0]) for y in (self.lo[1], self.hi[1])
                            for z in (self.lo[2], self.hi[2])])
        h = float((corners @ self.up).min())
        return Ground(height=h - 1e-4 * max(self.diagonal, 1e-6), center=tuple(self.center),
                      radius=max(self.diagonal, 1e-6), up=tuple(self.up), **kw)


# ---------------------------------------------------------------------------------------------
# rendering
# ---------------------------------------------------------------------------------------------
def _merge(meshes: Sequence[Mesh]):
    """One vertex/triangle array for a frame, with per-triangle colours and (if any mesh has
    them) per-vertex colours."""
    meshes = [m for m in meshes if len(m.triangles)]
    if not meshes:
        return None
    verts, tris, fcol, vcol = [], [], [], []
    any_vc = any(m.vertex_colors is not None for m in meshes)
    off = 0
    for m in meshes:
        t = m.triangles
        v = m.vertices
        good = np.isfinite(v).all(axis=1)
        keep = good[t].all(axis=1) if not good.all() else None
        if keep is not None:
            t = t[keep]
        verts.append(v if keep is None else np.where(good[:, None], v, 0.0))
        tris.append(t + off)
        c = m.color if keep is None or m.color.ndim == 1 else m.color[keep]
        fcol.append(np.broadcast_to(c, (len(t), 3)))
        if any_vc:
            vcol.append(m.vertex_colors if m.vertex_colors is not None
                        else np.ones((len(v), 3), dtype=np.float32))
        off += len(v)
    V = np.ascontiguousarray(np.concatenate(verts), dtype=np.float32)
    F = np.ascontiguousarray(np.concatenate(tris), dtype=np.uint32)
    FC = np.ascontiguousarray(np.concatenate(fcol), dtype=np.float32)
    VC = np.ascontiguousarray(np.concatenate(vcol), dtype=np.float32) if any_vc else None
    if not len(F):
        return None
    return V, F, FC, VC


def _light_dir(camera: Camera) -> np.ndarray:
    """Key light: from the upper left, slightly behind the camera (camera relative)."""
    L = -0.55 * camera.right - 1.0 * camera.down - 0.45 * camera.forward
    return L / np.linalg.norm(L)


class _View:
    """What a frame's rendering needs that depends only on the camera, size and ground: rays,
    normalised directions, the ground plane's hits, fade and background."""

    def __init__(self, o3d, camera: Camera, size, background, ground: Ground | None, light):
        w, h = size
        self.n = w * h
        dirs = camera.ray_directions(size).reshape(-1, 3)
        self.eye = camera.eye
        self.rays = o3d.core.Tensor(np.ascontiguousarray(
            np.concatenate([np.broadcast_to(self.eye, dirs.shape), dirs], axis=1), dtype=np.float32))
        self.dn = (dirs / np.linalg.norm(dirs, axis=1, keepdims=True)).astype(np.float32)
        self.L = (_light_dir(camera) if light is None
                  else np.asarray(light, dtype=np.float64) / np.linalg.norm(light))
        bg = srgb_decode(np.asarray(background, dtype=np.float32)[:3] / 255.0)
        self.base = np.empty((self.n, 3), dtype=np.float32)
        self.base[:] = bg
        self.ground = ground
        self.g_idx = None
        if ground is not None:
            up = np.asarray(ground.up, dtype=np.float64)
            up /= np.linalg.norm(up)
            denom = dirs @ up
            with np.errstate(divide="ignore", invalid="ignore"):
                tg = (ground.height - float(self.eye @ up)) / denom
            on = np.isfinite(tg) & (tg > 0)
            idx = np.flatnonzero(on)
            p = self.eye[None, :] + dirs[idx] * tg[idx][:, None]
            e1 = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 0.0, 1.0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(up, e1)
            rel = p - np.asarray(ground.center, dtype=np.float64)
            self.g_uv = np.stack([rel @ e1, rel @ e2], axis=1)
            r2 = (self.g_uv ** 2).sum(axis=1) / (ground.radius * ground.radius)
            fade = np.exp(-0.6 * r2).astype(np.float32)
            keep = fade > 1.0 / 1024
            self.g_idx, self.g_t, self.g_p = idx[keep], tg[idx][keep].astype(np.float32), p[keep]
            self.g_uv, self.g_fade = self.g_uv[keep], fade[keep]
            self.base[self.g_idx] *= (1.0 - ground.shade * self.g_fade)[:, None]
            self.up, self.e1, self.e2 = up, e1, e2
            self.L_up = float(self.L @ up)


def _render_one(o3d, meshes, view: _View, *, ambient, key, fill, nthreads):
    """Linear (N, 3) colours and (N,) depth of one frame."""
    img = view.base.copy()
    depth = np.full(view.n, np.inf, dtype=np.float32)
    merged = _merge(meshes)
    if merged is None:
        return img, depth
    V, F, FC, VC = merged
    scene = o3d.t.geometry.RaycastingScene(nthreads=nthreads)
    scene.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(F))
    ans = scene.cast_rays(view.rays, nthreads=nthreads)
    t = ans["t_hit"].numpy()
    hit = np.flatnonzero(np.isfinite(t))
    depth[hit] = t[hit]
    if len(hit):
        prim = ans["primitive_ids"].numpy()[hit]
        n = ans["primitive_normals"].numpy()[hit]
        dn = view.dn[hit]
        n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        nd = (n * dn).sum(axis=1)
        n = np.where((nd > 0)[:, None], -n, n)  # two-sided: face the viewer
        lam = np.maximum(n @ view.L.astype(np.float32), 0.0)
        shade = ambient + key * lam + fill * np.abs(nd)
        col = FC[prim]
        if VC is not None:
            uv = ans["primitive_uvs"].numpy()[hit]
            tri = F[prim]
            b0 = 1.0 - uv[:, 0] - uv[:, 1]
            col = col * (b0[:, None] * VC[tri[:, 0]] + uv[:, 0:1] * VC[tri[:, 1]]
                         + uv[:, 1:2] * VC[tri[:, 2]])
        img[hit] = col * shade[:, None]
    g = view.ground
    if g is not None and len(view.g_idx) and view.L_up > 1e-3:
        # the shadow lies inside the frame's bounding box projected along the light
        lo, hi = V.min(axis=0).astype(np.float64), V.max(axis=0).astype(np.float64)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        s = (corners @ view.up - g.height) / view.L_up
        proj = corners - s[:, None] * view.L[None, :] - np.asarray(g.center, dtype=np.float64)
        a, b = proj @ view.e1, proj @ view.e2
        cand = ((view.g_uv[:, 0] >= a.min()) & (view.g_uv[:, 0] <= a.max())
                & (view.g_uv[:, 1] >= b.min()) & (view.g_uv[:, 1] <= b.max())
                & ~(depth[view.g_idx] < view.g_t))
        c = np.flatnonzero(cand)
        if len(c):
            eps = 1e-4 * g.radius
            o = view.g_p[c] + view.up * eps
            srays = np.ascontiguousarray(np.concatenate([o, np.broadcast_to(view.L, o.shape)], axis=1),
                                         dtype=np.float32)
            occ = scene.test_occlusions(o3d.core.Tensor(srays), tnear=eps, nthreads=nthreads).numpy()
            c = c[occ]
            px = view.g_idx[c]
            img[px] *= (1.0 - g.shadow * view.g_fade[c] / (1.0 - g.shade * view.g_fade[c]))[:, None]
    return img, depth


_LUT_N = 16384
_LUT: np.ndarray | None = None


def _encode(linear: np.ndarray) -> np.ndarray:
    """Linear [0, 1] float -> sRGB uint8 through a lookup table (fast, deterministic)."""
    global _LUT
    if _LUT is None:
        _LUT = _to_uint8(srgb_encode(np.arange(_LUT_N, dtype=np.float64) / (_LUT_N - 1)))
    idx = np.clip(linear * (_LUT_N - 1) + 0.5, 0, _LUT_N - 1).astype(np.int32)
    return _LUT[idx]


def _downsample(a: np.ndarray, s: int, reduce: str = "mean") -> np.ndarray:
    if s == 1:
        return a
    h, w = a.shape[0] // s, a.shape[1] // s
    b = a.reshape(h, s, w, s, *a.shape[2:])
    return b.mean(axis=(1, 3)) if reduce == "mean" else b.min(axis=(1, 3))


def render_frames(frames, camera, size, *, n_frames: int | None = None, background=BACKGROUND,
                  ground: Ground | None = None, light=None, ambient: float = 0.22, key: float = 0.70,
                  fill: float = 0.22, supersample: int = 1, return_depth: bool = False,
                  nthreads: int = 0) -> list:
    """Render frames of triangle meshes.

    ``frames``: a sequence with one entry per frame, each a sequence of :class:`Mesh`; or a callable
    ``frames(i) -> sequence of Mesh`` together with ``n_frames`` (so frames can be built lazily).
    ``camera``: one :class:`Camera` for all frames or a sequence with one per frame.
    ``size``: (w, h) of each image. ``ground``: an optional :class:`Ground` receiving shadows.
    ``light``: world direction *towards* the key light (default: upper left of each camera).
    ``supersample``: rays per pixel along each axis (anti-aliasing; depth takes the nearest).

    Returns a list of (h, w, 3) uint8 sRGB images, or of ``(image, depth)`` pairs with
    ``return_depth`` (depth: (h, w) float32 camera-z distance, ``inf`` where nothing was hit).
    """
    from hoconv import o3d as _o3d

    o3d = _o3d.full()
    if callable(frames):
        if n_frames is None:
            raise ValueError("render_frames: pass n_frames with a callable")
        get = frames
    else:
        frames = list(frames)
        n_frames = len(frames) if n_frames is None else n_frames
        get = frames.__getitem__
    w, h = int(size[0]), int(size[1])
    if w < 1 or h < 1:
        raise ValueError(f"render_frames: bad size {size!r}")
    s = max(1, int(supersample))
    cams = [camera] * n_frames if isinstance(camera, Camera) else list(camera)
    if len(cams) != n_frames:
        raise ValueError(f"render_frames: {len(cams)} cameras for {n_frames} frames")
    out = []
    views: dict[int, _View] = {}
    for i in range(n_frames):
        cam = cams[i]
        if id(cam) not in views:
            views.clear()
            views[id(cam)] = _View(o3d, cam, (w * s, h * s), background, ground, light)
        img, depth = _render_one(o3d, get(i), views[id(cam)], ambient=ambient, key=key, fill=fill,
                                 nthreads=nthreads)
        img = _encode(_downsample(img.reshape(h * s, w * s, 3), s))
        out.append((img, _downsample(depth.reshape(h * s, w * s), s, "min")) if return_depth else img)
    return out


def render_frame(meshes: Sequence[Mesh], camera: Camera, size, **options):
    """One frame: :func:`render_frames` with a single entry (same options)."""
    return render_frames([meshes], camera, size, **options)[0]


# ---------------------------------------------------------------------------------------------
# contact sheet
# ---------------------------------------------------------------------------------------------
def _font():
    from PIL import ImageFont

    return ImageFont.load_default()


def _text_height(font) -> int:
    box = font.getbbox("Ag0|")
    return int(box[3] - min(box[1], 0)) + 1


def _fit(draw, text: str, font, width: int) -> str:
    if draw.textlength(text, font=font) <= width:
        return text
    while text and draw.textlength(text + "...", font=font) > width:
        text = text[:-1]
    return text + "..."


def contact_sheet(images, labels=None, title: str | None = None, *, columns: int | None = None,
                  pad: int = 6, background=(250, 250, 250), text_color=(30, 30, 30)):
    """Lay ``images`` out in a grid (about sqrt(N) columns) with one label line under each image
    and an optional title line on top. Returns an RGB :class:`PIL.Image.Image`.

    ``images``: (h, w, 3) or (h, w) uint8 arrays or PIL images (cells take the largest size);
    ``labels``: one string per image (or None).
    """
    from PIL import Image, ImageDraw

    pics = [im.convert("RGB") if isinstance(im, Image.Image) else
            Image.fromarray(np.asarray(im, dtype=np.uint8)).convert("RGB") for im in images]
    n = len(pics)
    if n == 0:
        raise ValueError("contact_sheet: no images")
    labels = list(labels) if labels is not None else [None] * n
    if len(labels) != n:
        raise ValueError(f"contact_sheet: {len(labels)} labels for {n} images")
    cols = columns or max(1, math.ceil(math.sqrt(n)))
    rows = math.ceil(n / cols)
    cw = max(p.width for p in pics)
    ch = max(p.height for p in pics)
    font = _font()
    th = _text_height(font)
    lab_h = th + 4 if any(lab for lab in labels) else 0
    title_h = th + 2 * pad if title else 0
    W = cols * cw + (cols + 1) * pad
    H = title_h + rows * (ch + lab_h) + (rows + 1) * pad
    sheet = Image.new("RGB", (W, H), tuple(background))
    draw = ImageDraw.Draw(sheet)
    if title:
        draw.text((pad, pad), _fit(draw, title, font, W - 2 * pad), fill=tuple(text_color), font=font)
    for i, (pic, lab) in enumerate(zip(pics, labels)):
        r, c = divmod(i, cols)
        x = pad + c * (cw + pad)
        y = title_h + pad + r * (ch + lab_h + pad)
        sheet.paste(pic, (x, y))
        if lab:
            draw.text((x + 2, y + ch + 2), _fit(draw, str(lab), font, cw - 4), fill=tuple(text_color), font=font)
    return sheet
