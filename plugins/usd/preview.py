"""Contact-sheet preview of a USD stage (``hoconv preview x.usda -o sheet.png``).

Draws every UsdGeom.Mesh (skinned ones through UsdSkel's own LBS) and Cube, posed at evenly
spaced times, in hoconv's metres/+Y-up frame, with the renderer of :mod:`hoconv_plugins.preview`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel, Vt

from hoconv.errors import InputError

from .asset import gf_to_np

GREY = (0.7, 0.7, 0.72)
_CUBE_FACES = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                        [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])


def _color(prim) -> tuple:
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
    if pv and pv.HasValue():
        v = pv.Get()
        if v is not None and len(v):
            return tuple(float(x) for x in v[0])
    return GREY


class UsdScene:
    def __init__(self, asset):
        self.asset = asset
        self.stage = asset.stage
        c = asset.conversion()
        self.c = c
        self.items = []  # (prim, local points (V,3) stage units, faces, colour, skinning query or None)
        self.skel_cache = UsdSkel.Cache()
        skinned = {}
        for root in (p for p in self.stage.Traverse() if p.IsA(UsdSkel.Root)):
            self.skel_cache.Populate(UsdSkel.Root(root), Usd.PrimDefaultPredicate)
            for b in self.skel_cache.ComputeSkelBindings(UsdSkel.Root(root), Usd.PrimDefaultPredicate):
                sq = self.skel_cache.GetSkelQuery(b.GetSkeleton())
                for target in b.GetSkinningTargets():
                    skinned[target.GetPrim().GetPath()] = (sq, target)
        for prim in self.stage.Traverse():
            if prim.IsA(UsdGeom.Mesh):
                got = asset.mesh_triangles(str(prim.GetPath()))
                if got is None or not len(got[1]):
                    continue
                pts = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(Usd.TimeCode.EarliestTime()), dtype=np.float64)
                self.items.append((prim, pts, got[1], _color(prim), skinned.get(prim.GetPath())))
            elif prim.IsA(UsdGeom.Cube):
                h = float(UsdGeom.Cube(prim).GetSizeAttr().Get() or 2.0) / 2
                pts = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)])
                self.items.append((prim, pts, _CUBE_FACES, _color(prim), None))
        if not self.items:
            raise InputError("has no meshes to preview", asset.path)

    def times(self, n: int) -> np.ndarray:
        t0, t1 = self.asset.time_range()
        return np.full(n, t0) if n == 1 or t1 <= t0 else np.linspace(t0, t1, n)

    def meshes(self, t: float):
        from hoconv_plugins.preview.render import Mesh

        code = Usd.TimeCode(float(t) * self.asset.time_codes_per_second)
        xf = UsdGeom.XformCache(code)
        out = []
        for prim, pts, faces, color, skin in self.items:
            if skin is not None:
                sq, target = skin
                p = Vt.Vec3fArray.FromNumpy(pts.astype(np.float32))
                if target.ComputeSkinnedPoints(sq.ComputeSkinningTransforms(code), p, code):
                    w = self.c @ gf_to_np(xf.GetLocalToWorldTransform(sq.GetPrim()))
                    v = np.array(p, dtype=np.float64)
                    out.append(Mesh(v @ w[:3, :3].T + w[:3, 3], faces, color))
                    continue
            w = self.c @ gf_to_np(xf.GetLocalToWorldTransform(prim))
            out.append(Mesh(pts @ w[:3, :3].T + w[:3, 3], faces, color))
        return out


def preview_sheet(asset, frames: int, size):
    from hoconv_plugins.preview.render import Framing, contact_sheet, render_frames

    scene = UsdScene(asset)
    w, h = int(size[0]), int(size[1])
    times = scene.times(frames)
    posed = [scene.meshes(t) for t in times]
    framing = Framing((w, h))
    for ms in posed:
        for m in ms:
            framing.add(m.vertices)
    images = render_frames(lambda k: posed[k], framing.camera(), (w, h), n_frames=frames, ground=framing.ground())
    step = (times[-1] - times[0]) / (frames - 1) if frames > 1 else 0.0
    dec = 2 if step >= 0.05 or step == 0 else 3
    labels = [f"t = {t:.{dec}f} s" for t in times]
    t0, t1 = asset.time_range()
    name = Path(asset.path).name if asset.path else "(new stage)"
    title = f"{name}  |  {frames} frame{'s' if frames != 1 else ''}, " + (f"{t0:.2f}-{t1:.2f} s" if t1 > t0 else "no animation")
    return contact_sheet(images, labels, title)
