"""Structured-light RGB-D sensor model (Kinect-v1-like projector-camera pair).

Depth pipeline per frame (all vectorised, open3d ``RaycastingScene``):

1. camera rays (precomputed once, pinhole, unnormalised so that ``t_hit`` is the depth z) give the
   true depth, the surface normal and which mesh was hit;
2. projector shadow: for every hit point a second ray towards the projector (offset ``baseline``
   along the camera's +x axis); if anything blocks it the pixel is a hole. Shadow rays are cast
   only for points that the moving geometry (hand, object) can shadow -- points whose projector
   ray falls inside the moving geometry's projector-image bounding box and lies behind its nearest
   point; the static room (table slab, wall, floor: convex boxes the projector sees from above)
   cannot shadow itself, so this is exact, not an approximation;
3. dropouts: grazing angles (> ``grazing_dropout_deg``), outside ``[z_min, z_max]``, very dark
   (IR-absorbing) surfaces with probability ``dark_dropout_prob``;
4. lateral noise: each pixel takes the measurement of a neighbour displaced by a Gaussian of
   ``sigma_L = lateral_px + lateral_angle_k * theta / (pi/2 - theta)`` px (Nguyen et al. 2012),
   rounded to whole pixels: ragged depth edges;
5. mixed pixels: at depth discontinuities larger than ``mixed_edge_m`` a pixel takes, with
   probability ``mixed_pixel_prob``, a value between the foreground and the background;
6. axial noise after Nguyen et al. 2012: ``sigma_z = a + b (z - z0)^2 (+ c / sqrt(z) * theta^2 /
   (pi/2 - theta)^2 above angle_noise_deg)``. Nguyen fitted the *output* of a Kinect, which includes
   disparity quantisation, so the Gaussian part is ``sqrt(sigma_z^2 - dz_q^2 / 12)`` and the total
   output spread matches ``sigma_z``;
7. disparity ``d = f b / z`` quantised to ``1/subpixel`` px, ``z = f b / d``, written in mm.

Colour: registered to the depth camera (same intrinsics, as a recorder with depth-to-colour
alignment writes), albedo x (ambient + Lambert from a lamp near the camera, treated as directional),
sRGB, Gaussian sensor noise of ``color_noise_dn`` DN.

Gaussian noise fields are windows of a seeded pool of N(0, 1) fields at offsets drawn from each
frame's own generator (see ``StructuredLightSensor._normal``): independent within a frame, and
~3x cheaper than fresh draws.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from hoconv import o3d as _o3d
from hoconv.errors import UsageError

o3d = _o3d.full()  # (loaded so that hoconv can still fork: hoconv.o3d)

LABEL_BACKGROUND, LABEL_HAND, LABEL_OBJECT, LABEL_PROP = 0, 1, 2, 3


@dataclass(frozen=True)
class SensorParams:
    """Every parameter of the simulated sensor (written to ``capture.json``). Lengths in metres,
    angles in degrees, colours linear RGB 0..1."""

    width: int = 640
    height: int = 480
    fx: float = 525.0
    fy: float = 525.0
    cx: float = 319.5
    cy: float = 239.5
    baseline: float = 0.075            # projector offset along the camera's +x axis
    fps: float = 30.0
    subpixel: int = 8                  # disparity quantisation: 1/8 px
    z_min: float = 0.4                 # working range
    z_max: float = 3.5
    sigma_a: float = 0.0012            # Nguyen: sigma_z = a + b (z - z0)^2
    sigma_b: float = 0.0019
    sigma_z0: float = 0.4
    sigma_angle_c: float = 0.0001      # Nguyen grazing-angle term c / sqrt(z) * theta^2/(pi/2-theta)^2
    angle_noise_deg: float = 60.0
    lateral_px: float = 0.8            # Nguyen lateral sigma_L = 0.8 px + 0.035 theta/(pi/2-theta)
    lateral_angle_k: float = 0.035
    grazing_dropout_deg: float = 80.0
    mixed_pixel_prob: float = 0.5
    mixed_edge_m: float = 0.02
    dark_albedo: float = 0.05          # surfaces darker than this absorb the IR pattern ...
    dark_dropout_prob: float = 0.6     # ... and drop out with this probability
    noise_scale: float = 1.0           # multiplies axial, lateral and colour noise (0 = none)
    color_noise_dn: float = 2.0
    ambient: float = 0.35
    lamp_offset: tuple = (0.05, 0.35, 0.0)   # lamp position relative to the camera (world axes)
    exposure: float = 1.15
    camera_position: tuple = (0.0, 0.42, 0.62)  # world, +Y up
    camera_target: tuple = (0.0, 0.10, -0.02)
    shadow_epsilon: float = 0.0015     # shadow ray start offset off the surface

    def validate(self) -> "SensorParams":
        def bad(name, why):
            raise UsageError(f"impossible sensor parameter {name}={getattr(self, name)!r}: {why}")
        for n in ("camera_position", "camera_target", "lamp_offset"):
            v = getattr(self, n)
            if not isinstance(v, (tuple, list)) or len(v) != 3 or not all(
                    isinstance(c, (int, float)) and not isinstance(c, bool) and np.isfinite(c) for c in v):
                bad(n, "must be three numbers x,y,z (metres, world)")
        for n in ("width", "height", "subpixel"):
            if int(getattr(self, n)) != getattr(self, n) or getattr(self, n) < 1:
                bad(n, "must be a positive integer")
        for n in ("fx", "fy", "baseline", "fps", "z_min", "z_max"):
            if not np.isfinite(getattr(self, n)) or getattr(self, n) <= 0:
                bad(n, "must be positive")
        if self.z_min >= self.z_max:
            bad("z_min", f"must be below z_max={self.z_max}")
        for n in ("mixed_pixel_prob", "dark_dropout_prob"):
            if not 0 <= getattr(self, n) <= 1:
                bad(n, "is a probability (0..1)")
        for n in ("sigma_a", "sigma_b", "sigma_angle_c", "lateral_px", "lateral_angle_k", "noise_scale",
                  "color_noise_dn", "mixed_edge_m", "shadow_epsilon"):
            if not np.isfinite(getattr(self, n)) or getattr(self, n) < 0:
                bad(n, "must be >= 0")
        if not 0 < self.grazing_dropout_deg <= 90:
            bad("grazing_dropout_deg", "must be in (0, 90]")
        if not 0 <= self.cx < self.width or not 0 <= self.cy < self.height:
            bad("cx", "the principal point must lie in the image")
        if np.linalg.norm(np.subtract(self.camera_target, self.camera_position)) < 1e-6:
            bad("camera_target", "must differ from camera_position")
        return self

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    @property
    def intrinsic_matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def camera_pose(self) -> np.ndarray:
        """(4, 4) world-from-camera (OpenCV camera axes: x right, y down, z forward)."""
        pos = np.asarray(self.camera_position, dtype=np.float64)
        z = np.asarray(self.camera_target, dtype=np.float64) - pos
        z /= np.linalg.norm(z)
        x = np.cross(z, [0.0, 1.0, 0.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, pos
        return m


NOISE_PRESETS = {
    "none": dict(noise_scale=0.0, mixed_pixel_prob=0.0, dark_dropout_prob=0.0),
    "default": {},
    "high": dict(noise_scale=2.0, mixed_pixel_prob=0.8, dark_dropout_prob=0.8),
}


def sensor_params(noise: str = "default", **overrides) -> SensorParams:
    if noise not in NOISE_PRESETS:
        raise UsageError(f"unknown noise preset {noise!r} (choose: {', '.join(NOISE_PRESETS)})")
    names = {f.name for f in dataclasses.fields(SensorParams)}
    for k in overrides:
        if k not in names:
            raise UsageError(f"unknown sensor parameter {k!r}")
    return dataclasses.replace(SensorParams(), **{**NOISE_PRESETS[noise], **overrides}).validate()


def sigma_z(p: SensorParams, z, theta=None) -> np.ndarray:
    """Nguyen et al. 2012 axial noise (m) at depth ``z`` (m) and angle ``theta`` (rad)."""
    z = np.asarray(z)
    f = z.dtype.type if z.dtype.kind == "f" else np.float64
    zd = z - f(p.sigma_z0)
    s = f(p.sigma_a) + f(p.sigma_b) * zd * zd
    if theta is not None:
        th = np.minimum(np.asarray(theta), f(np.radians(89.0)))
        steep = th > f(np.radians(p.angle_noise_deg))
        if np.any(steep):
            r = th / (f(np.pi / 2) - th)
            s = s + np.where(steep, f(p.sigma_angle_c) / np.sqrt(np.maximum(z, f(1e-3))) * r * r, f(0.0))
    return s


@dataclass
class SceneMesh:
    """A triangle mesh to render: world ``vertices (V, 3)``, ``faces (F, 3)``, linear ``albedo (3,)``,
    ``label`` (LABEL_*), ``dynamic`` (moves; may cast shadows on the room)."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    albedo: tuple
    label: int
    dynamic: bool = True


@dataclass
class Frame:
    """A rendered frame: ``depth_mm (H, W) uint16``, ``color (H, W, 3) uint8``, ``label (H, W) uint8``
    (what the camera ray hit, for ground truth), ``shadow (H, W) bool``."""

    depth_mm: np.ndarray
    color: np.ndarray
    label: np.ndarray
    shadow: np.ndarray
    hit_mesh: np.ndarray = field(repr=False, default=None)


class StructuredLightSensor:
    def __init__(self, params: SensorParams):
        self.p = params.validate()
        p = self.p
        self.pose = p.camera_pose()
        u, v = np.meshgrid(np.arange(p.width, dtype=np.float64), np.arange(p.height, dtype=np.float64))
        d_cam = np.stack([(u - p.cx) / p.fx, (v - p.cy) / p.fy, np.ones_like(u)], -1).reshape(-1, 3)
        self.d_cam_norm = np.linalg.norm(d_cam, axis=1).astype(np.float32)
        d_world = d_cam @ self.pose[:3, :3].T
        self.d_world = d_world.astype(np.float32)
        rays = np.concatenate([np.broadcast_to(self.pose[:3, 3], d_world.shape), d_world], 1)
        self.rays_np = rays.astype(np.float32).reshape(params.height, params.width, 6)
        self.rays = o3d.core.Tensor(self.rays_np.reshape(-1, 6))
        self.origin = self.pose[:3, 3].astype(np.float32)
        self.projector = (self.pose[:3, 3] + p.baseline * self.pose[:3, 0]).astype(np.float32)
        self.lamp = (self.pose[:3, 3] + np.asarray(p.lamp_offset)).astype(np.float32)
        self.fb = p.fx * p.baseline
        self.iy, self.ix = np.divmod(np.arange(p.width * p.height), p.width)
        self.iy2, self.ix2 = (a.reshape(p.height, p.width).astype(np.int32) for a in (self.iy, self.ix))
        self.d_cam = d_cam.astype(np.float32)
        self.inv_d_norm = (1.0 / self.d_cam_norm).astype(np.float32)
        self.proj_cam = np.array([p.baseline, 0.0, 0.0])
        self.cos_grazing = np.float32(np.cos(np.radians(p.grazing_dropout_deg)))
        # Gaussian noise comes from a pool of seeded N(0, 1) fields; each frame takes windows at
        # offsets drawn from its own generator (drawing ~2 M fresh normals per frame costs more
        # than the ray casting). Within a frame the values are independent N(0, 1).
        self._pool = np.random.default_rng(0x51DE).standard_normal((4, p.height + 64, p.width + 64), dtype=np.float32)
        c = np.asarray(p.camera_target, dtype=np.float64) - self.lamp
        self.light_dir = (-c / np.linalg.norm(c)).astype(np.float32)  # towards the lamp
        lin = np.linspace(0, 1, 4096)
        self.srgb_lut = (255.0 * np.where(lin <= 0.0031308, 12.92 * lin,
                                          1.055 * np.power(lin, 1 / 2.4) - 0.055)).astype(np.float32)

    def project(self, points) -> np.ndarray:
        """(N, 3) pixel (u, v) and depth z of world ``points (N, 3)``."""
        inv = np.linalg.inv(self.pose)
        c = np.asarray(points) @ inv[:3, :3].T + inv[:3, 3]
        return np.stack([self.p.fx * c[:, 0] / c[:, 2] + self.p.cx, self.p.fy * c[:, 1] / c[:, 2] + self.p.cy,
                         c[:, 2]], -1)

    @staticmethod
    def _scene(meshes):
        scene = o3d.t.geometry.RaycastingScene()
        for m in meshes:
            scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(m.vertices, dtype=np.float32)),
                                o3d.core.Tensor(np.ascontiguousarray(m.faces, dtype=np.uint32)))
        return scene

    def _static(self, meshes):
        """Cast the static room once (the sensor does not move): depth, normals, ids, self-shadow."""
        key = tuple(id(m) for m in meshes)
        if getattr(self, "_static_key", None) == key:
            return self._static_cache
        n_px = self.p.width * self.p.height
        if meshes:
            scene = self._scene(meshes)
            ans = scene.cast_rays(self.rays)
            z = ans["t_hit"].numpy().copy()
            gid = ans["geometry_ids"].numpy().astype(np.int64)
            n = ans["primitive_normals"].numpy().copy()
            hit = np.isfinite(z)
            q = self.origin + self.d_world[hit] * z[hit, None]
            to_p = self.projector - q
            start = q + to_p * (self.p.shadow_epsilon / np.linalg.norm(to_p, axis=1, keepdims=True))
            occ = np.zeros(n_px, dtype=bool)
            occ[hit] = scene.test_occlusions(o3d.core.Tensor(np.concatenate([start, self.projector - start], 1)
                                                             .astype(np.float32)), tnear=0.0, tfar=1.0).numpy()
        else:
            scene, z, gid, n = None, np.full(n_px, np.inf, np.float32), np.zeros(n_px, np.int64), \
                np.zeros((n_px, 3), np.float32)
            hit, occ = np.zeros(n_px, bool), np.zeros(n_px, bool)
        gid = np.where(hit, gid, -1)
        self._static_key, self._static_cache = key, (scene, z, gid, n, occ)
        return self._static_cache

    def _surface(self, n, d_world, inv_d_norm, gid, hit, albedo):
        """Per-pixel terms that depend only on what a ray hit: (cos to the camera, incidence angle,
        linear colour (N, 3) before sRGB)."""
        p = self.p
        ndot = np.einsum("ij,ij->i", n, d_world)  # n . d (unnormalised d)
        cos_cam = np.minimum(np.abs(ndot) * inv_d_norm, 1.0)
        th = np.arccos(cos_cam)
        lam = (n @ self.light_dir) * (-np.sign(ndot))  # lamp far enough to be directional
        shade = np.where(hit, p.ambient + (1 - p.ambient) * np.clip(lam, 0.0, 1.0), 1.0).astype(np.float32)
        lin = np.take(albedo, gid, axis=0) * (shade * np.float32(p.exposure))[:, None]
        return cos_cam, th, lin

    def _srgb(self, lin) -> np.ndarray:
        code = np.minimum((lin * 4095.0).astype(np.int32), 4095)
        return self.srgb_lut[code]

    def _normal(self, rng, *shape_extra) -> np.ndarray:
        """(H, W) view of N(0, 1) noise: a random window of a random pool field."""
        H, W = self.p.height, self.p.width
        k, oy, ox = rng.integers(0, 4), rng.integers(0, 64), rng.integers(0, 64)
        return self._pool[k, oy:oy + H, ox:ox + W]

    def render(self, meshes: list[SceneMesh], rng: np.random.Generator) -> Frame:
        """Render one frame. ``self.timing`` holds the seconds spent per stage (for profiling)."""
        import time
        timing, last = {}, [time.perf_counter()]

        def _tick(stage):
            now = time.perf_counter()
            timing[stage] = now - last[0]
            last[0] = now
        self.timing = timing
        p = self.p
        H, W = p.height, p.width
        static = [m for m in meshes if not m.dynamic]
        moving = [m for m in meshes if m.dynamic]
        order = static + moving
        albedo = np.zeros((len(order) + 1, 3), dtype=np.float32)
        labels = np.zeros(len(order) + 1, dtype=np.uint8)
        for k, m in enumerate(order):
            albedo[k], labels[k] = m.albedo, m.label
        miss_id = len(order)
        albedo[miss_id] = (0.02, 0.02, 0.025)
        _tick('static')
        s_scene, s_z, s_gid, s_n, s_shadow = self._static(static)
        z, gid, n = s_z.copy(), s_gid.copy(), s_n.copy()
        shadow = s_shadow.copy()
        scene = self._scene(moving) if moving else None
        fp = None
        if scene is not None:
            # only rays inside the moving geometry's image bounding box can hit it
            dv = np.vstack([m.vertices for m in moving])
            c = (dv - self.pose[:3, 3]) @ self.pose[:3, :3]
            u0, u1, v0, v1 = 0, W, 0, H
            if np.all(c[:, 2] > 1e-3):  # else (geometry behind the camera plane) cast everything
                u = p.fx * c[:, 0] / c[:, 2] + p.cx
                v = p.fy * c[:, 1] / c[:, 2] + p.cy
                u0, u1 = int(np.clip(np.floor(u.min()) - 1, 0, W)), int(np.clip(np.ceil(u.max()) + 2, 0, W))
                v0, v1 = int(np.clip(np.floor(v.min()) - 1, 0, H)), int(np.clip(np.ceil(v.max()) + 2, 0, H))
            if u1 > u0 and v1 > v0:
                sub = np.ascontiguousarray(self.rays_np[v0:v1, u0:u1].reshape(-1, 6))
                ans = scene.cast_rays(o3d.core.Tensor(sub))
                pix = (np.arange(v0, v1)[:, None] * W + np.arange(u0, u1)[None, :]).ravel()
                dz = ans["t_hit"].numpy()
                front = dz < z[pix]
                fp = pix[front]
                z[fp] = dz[front]
                gid[fp] = ans["geometry_ids"].numpy()[front].astype(np.int64) + len(static)
                n[fp] = ans["primitive_normals"].numpy()[front]
                shadow[fp] = False  # re-tested below
        _tick('cast')
        hit = np.isfinite(z)
        gid[~hit] = miss_id
        z[~hit] = 0.0
        # surface terms: the static room's are cached (same sensor, same lamp); only pixels that
        # see moving geometry are shaded anew
        skey = (id(s_scene), albedo[:len(static)].tobytes(), miss_id)
        if getattr(self, "_surf_key", None) != skey:
            self._surf_key = skey
            sgid = np.where(np.isfinite(s_z), s_gid, miss_id)
            c_s, th_s, lin_s = self._surface(s_n, self.d_world, self.inv_d_norm, sgid, np.isfinite(s_z), albedo)
            self._surf = (c_s, th_s, self._srgb(lin_s))
        cos_cam, th, col = (a.copy() for a in self._surf)
        if fp is not None and len(fp):
            c_f, th_f, lin_f = self._surface(n[fp], self.d_world[fp], self.inv_d_norm[fp], gid[fp], hit[fp], albedo)
            cos_cam[fp], th[fp], col[fp] = c_f, th_f, self._srgb(lin_f)

        # projector shadows cast by the moving geometry: only points inside its projector-image
        # footprint and behind its nearest point can be shadowed (camera-frame arithmetic)
        if moving and hit.any():
            dv = np.vstack([m.vertices for m in moving])
            dc = (dv - self.pose[:3, 3]) @ self.pose[:3, :3] - self.proj_cam  # projector-centred
            du, dvv = dc[:, 0] / dc[:, 2], dc[:, 1] / dc[:, 2]
            pu = (self.d_cam[:, 0] * z - np.float32(self.proj_cam[0])) / np.maximum(z, np.float32(1e-6))
            pv = self.d_cam[:, 1]
            m = np.float32(4.0 / p.fx)
            cand = hit & ~shadow & (z > dc[:, 2].min() - 0.01) & (pu >= du.min() - m) & (pu <= du.max() + m) & \
                (pv >= dvv.min() - m) & (pv <= dvv.max() + m)
            idx = np.flatnonzero(cand)
            if len(idx):
                q = self.origin + self.d_world[idx] * z[idx, None]
                to_p = self.projector - q
                start = q + to_p * (p.shadow_epsilon / np.sqrt(np.einsum("ij,ij->i", to_p, to_p))[:, None])
                rays_np = np.concatenate([start, self.projector - start], 1).astype(np.float32)
                occ = scene.test_occlusions(o3d.core.Tensor(rays_np), tnear=0.0, tfar=1.0).numpy().astype(bool)
                on_moving = gid[idx] >= len(static)
                if s_scene is not None and on_moving.any():  # the room can shadow moving geometry
                    occ[on_moving] |= s_scene.test_occlusions(o3d.core.Tensor(rays_np[on_moving]),
                                                              tnear=0.0, tfar=1.0).numpy().astype(bool)
                shadow[idx] = occ

        _tick('shadow')
        valid = hit & ~shadow & (cos_cam > self.cos_grazing) & (z >= p.z_min) & (z <= p.z_max)
        if p.dark_dropout_prob > 0:
            dark_mesh = albedo.mean(axis=1) < p.dark_albedo
            dark = dark_mesh[gid]
            if dark.any():
                di = np.flatnonzero(dark)
                drop = rng.random(len(di), dtype=np.float32) < p.dark_dropout_prob
                valid[di[drop]] = False

        _tick('dropouts')
        zz = z.reshape(H, W)
        vv = valid.reshape(H, W)
        th = th.reshape(H, W)
        if p.noise_scale > 0 and p.lateral_px > 0:
            sl = p.noise_scale * (p.lateral_px + p.lateral_angle_k * th / np.maximum(np.float32(np.pi / 2) - th, 1e-2))
            oy = np.rint(self._normal(rng) * sl).astype(np.int32)
            ox = np.rint(self._normal(rng) * sl).astype(np.int32)
            flat = (np.clip(self.iy2 + oy, 0, H - 1) * W + np.clip(self.ix2 + ox, 0, W - 1)).ravel()
            zz, vv, th = z[flat].reshape(H, W), valid[flat].reshape(H, W), th.ravel()[flat].reshape(H, W)
        _tick('lateral')
        if p.mixed_pixel_prob > 0:
            zz = zz.copy()
            dzr = zz[:, 1:] - zz[:, :-1]
            edge = vv[:, :-1] & vv[:, 1:] & (np.abs(dzr) > p.mixed_edge_m)
            ey, ex = np.nonzero(edge)
            if len(ey):
                pick = rng.random(len(ey), dtype=np.float32) < p.mixed_pixel_prob
                ey, ex = ey[pick], ex[pick]
                a = rng.uniform(0.15, 0.85, size=len(ey)).astype(np.float32)
                zz[ey, ex] += a * dzr[ey, ex]
        _tick('mixed')
        if p.noise_scale > 0:
            sig = sigma_z(p, zz, th).astype(np.float32) * np.float32(p.noise_scale)
            dq2 = (zz * zz * np.float32(1.0 / (self.fb * p.subpixel))) ** 2 / np.float32(12.0)
            sg = np.sqrt(np.maximum(sig * sig - dq2, 0.0))
            zz = zz + sg * self._normal(rng)
        _tick('axial')
        k = np.rint(np.float32(self.fb * p.subpixel) / np.maximum(zz, np.float32(1e-3)))
        dqz = np.float32(self.fb * p.subpixel) / np.maximum(k, np.float32(1.0))
        ok = vv & (dqz >= p.z_min) & (dqz <= p.z_max)
        depth_mm = np.where(ok, np.rint(dqz * np.float32(1000.0)), 0).astype(np.uint16)

        _tick('quantise')
        # colour: albedo x (ambient + Lambert from the lamp), sRGB through a lookup table
        # (computed above with the surface terms)
        col = col.reshape(H, W, 3)
        _tick('shading')
        if p.noise_scale > 0 and p.color_noise_dn > 0:
            amp = np.float32(p.color_noise_dn * p.noise_scale)
            for ch in range(3):
                col[..., ch] += self._normal(rng) * amp
        np.clip(col, 0, 255, out=col)
        color = np.rint(col, out=col).astype(np.uint8)
        shadow = shadow
        _tick('color_noise')
        return Frame(depth_mm, color, labels[gid].reshape(H, W), shadow.reshape(H, W), gid.reshape(H, W))
