"""A USD stage re-expressed as a glTF document, for writing a USD input as ``.glb`` / ``.gltf`` / ``.fbx``.

What is carried: every Xformable prim as a node (the same hierarchy and names), its rest
transform and its animated local transform (sampled at every authored time sample of its xform
ops, and at every time code in between when an Euler ``rotate*`` op is animated, so glTF's linear
interpolation follows USD's), ``UsdGeom.Mesh`` prims as triangle meshes (fan-triangulated, vertex
normals computed, a constant ``displayColor`` as the material's base colour), ``customData`` as
node ``extras`` and the root layer's ``customLayerData['hoconv']`` as ``asset.extras.hoconv``.
Everything is converted to glTF's conventions (metres, +Y up, seconds), exactly as
:class:`~hoconv_plugins.usd.asset.UsdAsset` reports it.

What is not (each reported as one warning): skeletons and skinned meshes, cameras, lights, other
gprims (Cube, Sphere, ...), materials beyond the display colour, primvars such as UVs, and
time-varying points.
"""
from __future__ import annotations

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel

from hoconv import __version__, so3
from hoconv.hand import vertex_normals

from .asset import UsdAsset, from_vt, gf_to_np

FLOAT, UINT = 5126, 5125
EULER = {UsdGeom.XformOp.TypeRotateX, UsdGeom.XformOp.TypeRotateY, UsdGeom.XformOp.TypeRotateZ,
         UsdGeom.XformOp.TypeRotateXYZ, UsdGeom.XformOp.TypeRotateXZY, UsdGeom.XformOp.TypeRotateYXZ,
         UsdGeom.XformOp.TypeRotateYZX, UsdGeom.XformOp.TypeRotateZXY, UsdGeom.XformOp.TypeRotateZYX}


def _trs_json(m: np.ndarray) -> dict:
    t, q, s = so3.decompose(m)
    out = {}
    if np.abs(t).max() > 0:
        out["translation"] = [float(x) for x in t]
    if np.abs(q - [0, 0, 0, 1]).max() > 0:
        out["rotation"] = [float(x) for x in so3.normalize(q)]
    if np.abs(s - 1).max() > 1e-12:
        out["scale"] = [float(x) for x in s]
    return out


def gltf_from_stage(asset: UsdAsset):
    """(GltfAsset, warnings): ``asset``'s scene and animation as a glTF document (module doc)."""
    from hoconv_plugins.gltf.asset import GltfAsset
    from hoconv_plugins.gltf.document import new_document

    stage = asset.stage
    c = asset.conversion()
    ci = np.linalg.inv(c)
    tcps = asset.time_codes_per_second
    doc = new_document(f"hoconv {__version__} (from USD)")
    j = doc.json
    pred = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    dropped: dict[str, int] = {}

    def drop(what):
        dropped[what] = dropped.get(what, 0) + 1

    prims, index = [], {}
    it = iter(Usd.PrimRange.Stage(stage, pred))
    for prim in it:
        if prim.IsA(UsdSkel.Skeleton) or prim.IsA(UsdSkel.Root) and any(
                p.IsA(UsdSkel.Skeleton) for p in Usd.PrimRange(prim, pred)):
            drop("skeleton" if prim.IsA(UsdSkel.Skeleton) else "skinned character")
            it.PruneChildren()
            continue
        if not prim.IsA(UsdGeom.Xformable):
            if prim.IsA(UsdGeom.Imageable) or prim.GetTypeName() == "Material":
                drop(str(prim.GetTypeName()) or "prim")
            continue
        if prim.IsA(UsdGeom.Camera):
            drop("camera")
        elif prim.IsA(UsdGeom.Gprim) and not prim.IsA(UsdGeom.Mesh):
            drop(str(prim.GetTypeName()))
        elif str(prim.GetTypeName()).endswith("Light"):
            drop("light")
        index[prim.GetPath()] = len(prims)
        prims.append(prim)

    nodes, roots = [], []
    anim_targets = []  # (node index, prim)
    meshes, materials = [], {}
    for i, prim in enumerate(prims):
        node = {"name": prim.GetName()}
        parent = prim.GetParent()
        while parent and not parent.IsPseudoRoot() and parent.GetPath() not in index:
            parent = parent.GetParent()
        if parent and parent.GetPath() in index:
            nodes[index[parent.GetPath()]].setdefault("children", []).append(i)
        else:
            roots.append(i)
        node.update(_trs_json(asset.rest_local(str(prim.GetPath()))))
        extras = {str(k): from_vt(v) for k, v in prim.GetCustomData().items()}
        if extras:
            node["extras"] = extras
        ops = UsdGeom.Xformable(prim).GetOrderedXformOps()
        if any(op.GetNumTimeSamples() > 0 for op in ops):
            anim_targets.append((i, prim, ops))
        if prim.IsA(UsdGeom.Mesh):
            tri = asset.mesh_triangles(str(prim.GetPath()))
            mesh = UsdGeom.Mesh(prim)
            if mesh.GetPointsAttr().GetNumTimeSamples() > 1:
                drop("time-varying mesh points")
            if [p for p in UsdGeom.PrimvarsAPI(prim).GetPrimvarsWithAuthoredValues()
                    if str(p.GetPrimvarName()) != "displayColor"]:
                drop("mesh primvar")
            if tri is not None and len(tri[1]):
                v, f = tri
                prim_json = {"attributes": {
                    "POSITION": doc.add_accessor(v.astype(np.float32), FLOAT, "VEC3", target=34962, minmax=True),
                    "NORMAL": doc.add_accessor(vertex_normals(v, f).astype(np.float32), FLOAT, "VEC3", target=34962)},
                    "indices": doc.add_accessor(f.reshape(-1, 1).astype(np.uint32), UINT, "SCALAR", target=34963)}
                col = mesh.GetDisplayColorPrimvar()
                value = col.Get() if col and col.HasAuthoredValue() else None
                if value is not None and len(value) >= 1:
                    key = tuple(round(float(x), 9) for x in value[0])
                    if key not in materials:
                        materials[key] = len(materials)
                        j.setdefault("materials", []).append(
                            {"name": f"displayColor_{len(materials)}",
                             "pbrMetallicRoughness": {"baseColorFactor": [*key, 1.0], "metallicFactor": 0.0}})
                    prim_json["material"] = materials[key]
                    if len(value) > 1:
                        drop("per-face or per-vertex displayColor")
                meshes.append({"name": prim.GetName(), "primitives": [prim_json]})
                node["mesh"] = len(meshes) - 1
        nodes.append(node)
    j["nodes"] = nodes
    if meshes:
        j["meshes"] = meshes
    default = stage.GetDefaultPrim()
    j["scenes"] = [{"name": default.GetName() if default else "scene", "nodes": roots}]
    j["scene"] = 0

    # animation: local transforms sampled at the ops' time samples
    rng = asset.time_code_range()
    samplers, channels = [], []
    for i, prim, ops in anim_targets:
        codes = sorted({float(t) for op in ops for t in op.GetAttr().GetTimeSamples()})
        if any(op.GetOpType() in EULER and op.GetNumTimeSamples() > 1 for op in ops):
            codes = sorted(set(codes) | set(np.arange(np.ceil(codes[0]), np.floor(codes[-1]) + 1).tolist()))
        xf = UsdGeom.Xformable(prim)
        local = np.stack([c @ gf_to_np(xf.GetLocalTransformation(Usd.TimeCode(t))) @ ci for t in codes])
        t, q, s = so3.decompose(local)
        q = so3.continuous(so3.normalize(q), axis=0)
        times = doc.add_accessor((np.array(codes) / tcps).astype(np.float32)[:, None], FLOAT, "SCALAR", minmax=True)
        for path, vals, typ in (("translation", t, "VEC3"), ("rotation", q, "VEC4"), ("scale", s, "VEC3")):
            if np.ptp(vals, axis=0).max() == 0 and len(codes) > 1:
                continue  # constant: the node's rest value holds it
            out = doc.add_accessor(vals.astype(np.float32), FLOAT, typ)
            samplers.append({"input": times, "output": out, "interpolation": "LINEAR"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": i, "path": path}})
    if channels:
        j["animations"] = [{"name": "default", "samplers": samplers, "channels": channels}]
    elif rng is not None and asset.animation_names():
        drop("time-sampled non-transform attribute")
    rec = stage.GetRootLayer().customLayerData.get("hoconv")
    if isinstance(rec, dict):
        j["asset"]["extras"] = {"hoconv": from_vt(rec)}
    warnings = []
    if dropped:
        what = ", ".join(f"{n} {k}{'s' if n > 1 else ''}" for k, n in sorted(dropped.items()))
        warnings.append(f"USD -> glTF: not carried over: {what}")
    return GltfAsset(doc, asset.path), warnings
