"""Add a skinned, animated hand to a USD stage as UsdSkel (DESIGN.md section 7, in USD terms).

Layout, under the default prim (or the pseudo-root when the stage has none)::

    /<defaultPrim>/hoconv_<side>_hand            SkelRoot (customData hoconv {hand, rig})
        <side>_hand_skeleton                      Skeleton: joints "<side>_wrist/<side>_palm", ...
            <side>_hand_animation                 SkelAnimation: translations/rotations/scales
        <side>_hand_mesh                          Mesh, SkelBindingAPI: jointIndices/jointWeights (4)
        materials/hoconv_<side>_skin              Material + UsdPreviewSurface

Everything is authored in the stage's units and up axis (``C^-1 X C`` for transforms,
``C^-1 p`` for points; see :mod:`.asset`), so the hand lands on the object. When the default
prim's own transform is animated the SkelRoot resets the transform stack; a static one is
compensated with a constant matrix. Quaternions go through :mod:`hoconv.so3` (USD is wxyz).
"""
from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, UsdSkel, Vt

from hoconv import so3
from hoconv.errors import InputError
from hoconv.hand import JOINTS, PARENTS, TOPO_ORDER, vertex_normals, weights_f32

from .asset import from_vt, gf_to_np, np_to_gf, stage_to_hoconv, to_vt

SKIN_TONE = (0.80, 0.57, 0.45)






def joint_paths(side: str) -> list[str]:
    """The 26 joint tokens in USD order (parents first: :data:`hoconv.hand.TOPO_ORDER`)."""
    def path(j: int) -> str:
        chain = []
        while j >= 0:
            chain.append(f"{side}_{JOINTS[j]}")
            j = PARENTS[j]
        return "/".join(reversed(chain))
    return [path(j) for j in TOPO_ORDER]


def _matrices(ms) -> Vt.Matrix4dArray:
    return Vt.Matrix4dArray([np_to_gf(m) for m in ms])


def _quats_slow(q_xyzw) -> Vt.QuatfArray:
    wxyz = so3.xyzw_to_wxyz(so3.normalize(q_xyzw))
    return Vt.QuatfArray([Gf.Quatf(float(w), Gf.Vec3f(float(x), float(y), float(z))) for w, x, y, z in wxyz])


def _buffer_layout_is_xyzw() -> bool:
    """GfQuatf's constructor takes (w, x, y, z), but in memory it is (imaginary xyz, real w), so
    ``Vt.QuatfArray.FromNumpy`` takes xyzw rows. Checked once against the explicit constructor."""
    probe = np.array([[0.1, 0.2, 0.3, 0.9]], dtype=np.float32) / np.float32(np.sqrt(0.95))
    try:
        a, b = Vt.QuatfArray.FromNumpy(probe)[0], _quats_slow(probe.astype(np.float64))[0]
    except Exception:
        return False
    return bool(np.allclose([a.GetReal(), *a.GetImaginary()], [b.GetReal(), *b.GetImaginary()], atol=1e-6))


_FAST_QUATS = _buffer_layout_is_xyzw()


def _quats(q_xyzw) -> Vt.QuatfArray:
    """Vt.QuatfArray of unit quaternions given xyzw (the order is USD's wxyz once constructed)."""
    if not _FAST_QUATS:
        return _quats_slow(q_xyzw)
    return Vt.QuatfArray.FromNumpy(np.ascontiguousarray(so3.normalize(q_xyzw), dtype=np.float32))


def _is_identity(m, tol=1e-12) -> bool:
    return bool(np.allclose(m, np.eye(4), atol=tol, rtol=0))


def estimate_fps(times) -> float | None:
    """Frames per second of uniformly sampled ``times`` (None if not uniform)."""
    t = np.asarray(times, dtype=np.float64)
    if len(t) < 2:
        return None
    d = np.diff(t)
    if np.ptp(d) > 1e-6 * max(d.mean(), 1e-9):
        return None
    fps = 1.0 / d.mean()
    return float(round(fps)) if abs(fps - round(fps)) < 1e-6 else float(fps)


def add_hand(stage: Usd.Stage, rig, motion, *, animation: str | None = None, extras: dict | None = None,
             path=None, new: bool = False) -> dict:
    """Author the hand of ``rig`` driven by ``motion`` (None: bind pose only) into ``stage``'s
    edit target. Returns the paths written."""
    side = rig.side
    default = stage.GetDefaultPrim()
    parent = default if default else stage.GetPseudoRoot()
    root_path = parent.GetPath().AppendChild(f"hoconv_{side}_hand")
    if stage.GetPrimAtPath(root_path):
        raise InputError(f"already has a {side} hand (prim {root_path}); convert the original asset instead", path)

    if motion is not None:
        times = np.asarray(motion.times, dtype=np.float64)
        if len(times) < 1 or np.any(np.diff(times) <= 0) or not np.all(np.isfinite(times)):
            raise InputError("hand motion times must be finite and increase strictly", path)
        if new:
            fps = estimate_fps(times)
            if fps:
                stage.SetTimeCodesPerSecond(fps)
                stage.SetFramesPerSecond(fps)

    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    up = str(UsdGeom.GetStageUpAxis(stage))
    c = stage_to_hoconv(mpu, up)
    ci = np.linalg.inv(c)
    r_quat = so3.from_matrix(c[:3, :3] / mpu)  # rotation part of C

    # -- SkelRoot, placed in stage world --------------------------------------------------------
    skel_root = UsdSkel.Root.Define(stage, root_path)
    root_prim = skel_root.GetPrim()
    root_prim.SetCustomDataByKey("hoconv", {"hand": side, "rig": rig.name})
    if parent and not parent.IsPseudoRoot() and parent.IsA(UsdGeom.Xformable):
        varying = False
        p = parent
        while p and not p.IsPseudoRoot():
            if p.IsA(UsdGeom.Xformable) and UsdGeom.Xformable(p).TransformMightBeTimeVarying():
                varying = True
                break
            p = p.GetParent()
        if varying:
            skel_root.SetResetXformStack(True)
        else:
            pw = gf_to_np(UsdGeom.XformCache(Usd.TimeCode.Default()).GetLocalToWorldTransform(parent))
            if not _is_identity(pw):
                skel_root.AddTransformOp(opSuffix="hoconvCompensate").Set(np_to_gf(np.linalg.inv(pw)))

    # -- Skeleton -----------------------------------------------------------------------------------
    joints = joint_paths(side)
    order = list(TOPO_ORDER)
    skel = UsdSkel.Skeleton.Define(stage, root_path.AppendChild(f"{side}_hand_skeleton"))
    skel.CreateJointsAttr(Vt.TokenArray(joints))
    skel.CreateJointNamesAttr(Vt.TokenArray([f"{side}_{JOINTS[j]}" for j in order]))
    bind_h = rig.rest_world()
    rest_h = rig.rest_local()
    skel.CreateBindTransformsAttr(_matrices([ci @ bind_h[j] @ c for j in order]))
    skel.CreateRestTransformsAttr(_matrices([ci @ rest_h[j] @ c for j in order]))
    skel.GetPrim().SetCustomDataByKey("hoconv", {"rig": rig.name, "side": side})

    # -- mesh -----------------------------------------------------------------------------------------
    verts = np.asarray(rig.vertices, dtype=np.float64)
    faces = np.asarray(rig.faces, dtype=np.int64)
    pts = (verts @ ci[:3, :3].T + ci[:3, 3]).astype(np.float32)
    nrm = vertex_normals(verts, faces) @ (ci[:3, :3] * mpu).T
    nrm = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)).astype(np.float32)
    mesh = UsdGeom.Mesh.Define(stage, root_path.AppendChild(f"{side}_hand_mesh"))
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.reshape(-1).astype(np.int32)))
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(nrm))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    mesh.CreateDoubleSidedAttr(False)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, pts.min(0))), Gf.Vec3f(*map(float, pts.max(0)))]))
    mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([Gf.Vec3f(*SKIN_TONE)]))
    usd_index = np.empty(26, dtype=np.int32)
    usd_index[order] = np.arange(26, dtype=np.int32)
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateJointIndicesPrimvar(False, 4).Set(
        Vt.IntArray.FromNumpy(usd_index[np.asarray(rig.skin_joints, dtype=np.int64)].reshape(-1)))
    binding.CreateJointWeightsPrimvar(False, 4).Set(Vt.FloatArray.FromNumpy(weights_f32(rig.skin_weights).reshape(-1)))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])

    looks = UsdGeom.Scope.Define(stage, root_path.AppendChild("materials"))
    mat = UsdShade.Material.Define(stage, looks.GetPath().AppendChild(f"hoconv_{side}_skin"))
    shader = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("surface"))
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*SKIN_TONE))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.65)
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)

    result = {"root": str(root_path), "skeleton": str(skel.GetPath()), "mesh": str(mesh.GetPath()),
              "material": str(mat.GetPath()), "animation": None}
    if motion is None:
        return result

    # -- animation ------------------------------------------------------------------------------------
    tcps = float(stage.GetTimeCodesPerSecond())
    anim = UsdSkel.Animation.Define(stage, skel.GetPath().AppendChild(f"{side}_hand_animation"))
    anim.CreateJointsAttr(Vt.TokenArray(joints))
    anim.GetPrim().SetCustomDataByKey("hoconv", {"animation": animation or "hoconv_hand", "side": side})
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])

    T = len(times)
    wt, wq, _ws = so3.decompose(np.asarray(motion.wrist, dtype=np.float64))
    rots = np.array(motion.rotations, dtype=np.float64)
    wrist = JOINTS.index("wrist")
    trans_h = np.broadcast_to(rig.rest_translations, (T, 26, 3)).copy()
    trans_h[:, wrist] = wt
    rots[:, wrist] = wq
    rots = so3.normalize(rots)
    # local transforms in stage conventions: C^-1 L C -> translation R^-1 t / mpu, rotation R^-1 q R
    trans_s = trans_h @ (ci[:3, :3]).T
    trans_s[:, wrist] += ci[:3, 3]
    rots_s = so3.multiply(so3.multiply(so3.conjugate(r_quat), rots), r_quat)
    rots_s = so3.continuous(rots_s, axis=0)
    trans_s = trans_s[:, order].astype(np.float32)
    rots_s = rots_s[:, order]
    scales = Vt.Vec3hArray([Gf.Vec3h(1.0, 1.0, 1.0)] * 26)
    s_attr = anim.CreateScalesAttr()
    t_attr = anim.CreateTranslationsAttr()
    r_attr = anim.CreateRotationsAttr()
    for k in range(T):  # all three time-sampled on the same codes (scales are 1: rigid joints)
        code = Usd.TimeCode(float(times[k]) * tcps)
        t_attr.Set(Vt.Vec3fArray.FromNumpy(trans_s[k]), code)
        r_attr.Set(_quats(rots_s[k]), code)
        s_attr.Set(scales, code)

    # -- timeline -------------------------------------------------------------------------------------
    start, end = float(times[0]) * tcps, float(times[-1]) * tcps
    if stage.HasAuthoredTimeCodeRange():
        start, end = min(start, stage.GetStartTimeCode()), max(end, stage.GetEndTimeCode())
    else:
        from .asset import UsdAsset
        rng = UsdAsset(stage)._scan_sample_codes()
        if rng:
            start, end = min(start, rng[0]), max(end, rng[1])
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(end)

    # -- record ---------------------------------------------------------------------------------------
    layer = stage.GetRootLayer()
    cld = dict(layer.customLayerData)
    rec = from_vt(dict(cld.get("hoconv") or {}))
    hands = [h for h in (rec.get("hands") or []) if isinstance(h, dict) and h.get("side") != side]
    hands.append({"side": side, "rig": rig.name, "root": str(root_path), "mesh": str(mesh.GetPath()),
                  "animation": animation or "hoconv_hand", "skeleton": str(skel.GetPath()),
                  "animation_prim": str(anim.GetPath())})
    rec["hands"] = hands  # a list of dicts like glTF's: stored as a JSON string (see asset.to_vt)
    if extras:
        rec.update(extras)
    cld["hoconv"] = to_vt(rec)
    layer.customLayerData = cld
    result["animation"] = str(anim.GetPath())
    return result
