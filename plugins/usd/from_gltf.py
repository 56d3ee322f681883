"""Author a glTF object animation as a USD stage (for examples, tests and benchmarks).

Not a general glTF -> USD converter: nodes become Xform prims with ``translate, orient, scale``
ops (``matrix`` nodes a ``transform`` op), time-sampled at the animation's keys (LINEAR channels
exactly: USD interpolates translations linearly and slerps quaternions like glTF (orient ops are
double precision: USD slerps a quatf in float, 1e-5 off for large steps); STEP and
CUBICSPLINE channels are resampled at 60 Hz), each mesh (triangles only) a child ``Mesh`` prim
``<node>_geom`` with a displayColor from its material, node ``extras`` the prim's ``customData``
and ``asset.extras`` the layer's ``customLayerData``. Skins, cameras, morph targets, textures
are not carried over (:func:`dropped_by_usd` names them). Optionally in other units / Z up (the stage then reads back identically
through :class:`~hoconv_plugins.usd.asset.UsdAsset`).

    python -m hoconv_plugins.usd.from_gltf in.glb out.usda [--cm] [--z-up] [--fps 24]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, Vt

from hoconv import so3

from .asset import stage_to_hoconv, to_vt

RESAMPLE_HZ = 60.0


def _unique(name: str, used: set) -> str:
    base = Tf.MakeValidIdentifier(name or "node")
    out, k = base, 1
    while out in used:
        k += 1
        out = f"{base}_{k}"
    used.add(out)
    return out


def stage_from_gltf(asset, *, meters_per_unit: float = 1.0, up_axis: str = "Y",
                    time_codes_per_second: float = 24.0, identifier: str = "from_gltf.usda") -> Usd.Stage:
    """An in-memory stage holding ``asset``'s (a GltfAsset) scene and node animation."""
    from hoconv_plugins.gltf import animation as ganim

    doc = asset.doc
    j = doc.json
    stage = Usd.Stage.CreateInMemory(identifier)
    UsdGeom.SetStageMetersPerUnit(stage, float(meters_per_unit))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if str(up_axis).upper() == "Z" else UsdGeom.Tokens.y)
    stage.SetTimeCodesPerSecond(float(time_codes_per_second))
    stage.SetFramesPerSecond(float(time_codes_per_second))
    c = stage_to_hoconv(meters_per_unit, up_axis)
    ci = np.linalg.inv(c)
    r = so3.from_matrix(c[:3, :3] / meters_per_unit)
    r_inv = so3.conjugate(r)
    perm = np.abs(np.round(ci[:3, :3] * meters_per_unit))  # axis permutation of the up change

    scenes = j.get("scenes") or [{"nodes": list(range(len(j.get("nodes", []))))}]
    scene = scenes[j.get("scene", 0)]
    root_name = _unique(scene.get("name") or "World", set())
    if root_name in {n.get("name") for n in j.get("nodes", [])}:
        root_name = _unique("World", {root_name})
    root = UsdGeom.Xform.Define(stage, f"/{root_name}")
    stage.SetDefaultPrim(root.GetPrim())

    nodes = j.get("nodes", [])
    anims = list(range(len(j.get("animations", []) or [])))
    channels = {}
    for a in anims:
        an = j["animations"][a]
        for ch in an.get("channels", []):
            tgt = ch["target"]
            if "node" in tgt and tgt.get("path") in ganim.PATH_SIZES and (tgt["node"], tgt["path"]) not in channels:
                channels[(tgt["node"], tgt["path"])] = an["samplers"][ch["sampler"]]
    t0, t1 = asset.time_range() if anims else (0.0, 0.0)

    def keys_of(sampler) -> np.ndarray:
        keys = doc.read_accessor(sampler["input"])[:, 0].astype(np.float64)
        if sampler.get("interpolation", "LINEAR") == "LINEAR":
            return keys
        n = max(2, int(np.ceil((keys[-1] - keys[0]) * RESAMPLE_HZ)) + 1)
        return np.unique(np.r_[np.linspace(keys[0], keys[-1], n), keys])

    def colour(mesh) -> tuple | None:
        for p in mesh.get("primitives", []):
            m = p.get("material")
            if m is not None:
                f = (j.get("materials", [])[m].get("pbrMetallicRoughness") or {}).get("baseColorFactor")
                if f:
                    return tuple(float(x) for x in f[:3])
        return None

    def add_mesh(parent_path, name, mesh_index):
        mesh = j["meshes"][mesh_index]
        vs, fs, ns, n = [], [], [], 0
        for p in mesh.get("primitives", []):
            if p.get("mode", 4) != 4 or "POSITION" not in p.get("attributes", {}):
                continue
            v = doc.read_accessor(p["attributes"]["POSITION"]).astype(np.float64)
            f = (doc.read_accessor(p["indices"]).reshape(-1, 3).astype(np.int64) if "indices" in p
                 else np.arange(len(v)).reshape(-1, 3))
            vs.append(v)
            fs.append(f + n)
            ns.append(doc.read_accessor(p["attributes"]["NORMAL"]).astype(np.float64)
                      if "NORMAL" in p["attributes"] else None)
            n += len(v)
        if not vs:
            return
        v = np.vstack(vs) @ ci[:3, :3].T
        f = np.vstack(fs)
        geom = UsdGeom.Mesh.Define(stage, parent_path.AppendChild(name))
        geom.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(v.astype(np.float32)))
        geom.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(f), 3, dtype=np.int32)))
        geom.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(f.reshape(-1).astype(np.int32)))
        geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        geom.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, v.min(0))), Gf.Vec3f(*map(float, v.max(0)))]))
        if all(x is not None for x in ns):
            nn = np.vstack(ns) @ (ci[:3, :3] * meters_per_unit).T
            geom.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(nn.astype(np.float32)))
            geom.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        col = colour(mesh)
        if col is not None:
            geom.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([Gf.Vec3f(*col)]))

    used_names = set()

    def add_node(parent_path, i):
        node = nodes[i]
        name = _unique(node.get("name", f"node_{i}"), used_names)
        xf = UsdGeom.Xform.Define(stage, parent_path.AppendChild(name))
        prim = xf.GetPrim()
        extras = node.get("extras")
        if isinstance(extras, dict):
            for k, v in extras.items():
                prim.SetCustomDataByKey(str(k), to_vt(v))
        animated = {p: channels[(i, p)] for p in ganim.PATH_SIZES if (i, p) in channels}
        if "matrix" in node and not animated:
            m = ci @ ganim.node_rest_matrix(node) @ c
            xf.AddTransformOp().Set(Gf.Matrix4d(m.T.tolist()))
        else:
            t, q, s = ganim.node_rest_trs(node)
            ops = (xf.AddTranslateOp(), xf.AddOrientOp(UsdGeom.XformOp.PrecisionDouble), xf.AddScaleOp())
            for op, path_, rest in zip(ops, ("translation", "rotation", "scale"), (t, q, s)):
                if path_ in animated:
                    times = keys_of(animated[path_])
                    vals = np.concatenate([rest[None], ganim.sample_sampler(doc, animated[path_], path_, times)])
                else:
                    times, vals = None, rest[None]
                if path_ == "translation":
                    vals = vals @ ci[:3, :3].T
                    conv = [Gf.Vec3d(*map(float, x)) for x in vals]
                elif path_ == "rotation":
                    vals = so3.continuous(so3.multiply(so3.multiply(r_inv, vals), r), axis=0)
                    wxyz = so3.xyzw_to_wxyz(vals)
                    conv = [Gf.Quatd(float(x[0]), Gf.Vec3d(*map(float, x[1:]))) for x in wxyz]
                else:
                    vals = vals @ perm.T
                    conv = [Gf.Vec3f(*map(float, x)) for x in vals]
                op.Set(conv[0])  # the node's rest value as the op's default (read back as its rest)
                if times is not None:
                    for tk, val in zip(times, conv[1:]):
                        op.Set(val, Usd.TimeCode(float(tk) * time_codes_per_second))
        if "mesh" in node:
            add_mesh(prim.GetPath(), _unique(f"{name}_geom", used_names), node["mesh"])
        for ch in node.get("children", []):
            add_node(prim.GetPath(), ch)

    for i in scene.get("nodes", []):
        add_node(root.GetPath(), i)
    if anims:
        stage.SetStartTimeCode(t0 * time_codes_per_second)
        stage.SetEndTimeCode(t1 * time_codes_per_second)
    ex = (j.get("asset") or {}).get("extras")
    cld = {"hoconv_source": str(asset.path.name) if asset.path else "gltf"}
    if isinstance(ex, dict) and isinstance(ex.get("hoconv"), dict):
        cld["hoconv"] = to_vt(ex["hoconv"])
    stage.GetRootLayer().customLayerData = cld
    return stage


def dropped_by_usd(asset) -> list[str]:
    """One warning naming what of ``asset`` (a GltfAsset) :func:`stage_from_gltf` does not carry."""
    j = asset.doc.json
    what = []
    for key, label in (("skins", "skin"), ("cameras", "camera"), ("images", "image"), ("textures", "texture")):
        n = len(j.get(key) or [])
        if n:
            what.append(f"{n} {label}{'s' if n > 1 else ''}")
    morph = sum(1 for m in j.get("meshes", []) or [] for p in m.get("primitives", []) if p.get("targets"))
    if morph:
        what.append(f"{morph} morph-target primitive{'s' if morph > 1 else ''}")
    other = sum(1 for m in j.get("meshes", []) or [] for p in m.get("primitives", []) if p.get("mode", 4) != 4)
    if other:
        what.append(f"{other} non-triangle primitive{'s' if other > 1 else ''}")
    weights = sum(1 for a in j.get("animations", []) or [] for c in a.get("channels", [])
                  if c.get("target", {}).get("path") == "weights")
    if weights:
        what.append(f"{weights} morph-weight channel{'s' if weights > 1 else ''}")
    if j.get("extensionsUsed"):
        what.append("extensions " + ", ".join(j["extensionsUsed"]))
    return [f"glTF -> USD: not carried over: {', '.join(what)}"] if what else []


def write_from_gltf(src, out, **options) -> Path:
    """Read the glTF ``src`` and write it as the USD file ``out`` (format by extension)."""
    from hoconv import api
    from hoconv.asset import atomic_output

    from .stage import export

    asset = api.read(src)
    stage = stage_from_gltf(asset, **options)
    out = Path(out)
    with atomic_output(out) as tmp:
        export(stage, tmp, None, usdz_root_name=out.stem)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hoconv_plugins.usd.from_gltf", description=__doc__.split("\n\n")[0])
    ap.add_argument("input")
    ap.add_argument("output")
    ap.add_argument("--cm", action="store_true", help="author in centimetres (metersPerUnit 0.01)")
    ap.add_argument("--z-up", action="store_true", help="author Z up")
    ap.add_argument("--fps", type=float, default=24.0, help="timeCodesPerSecond (default 24)")
    a = ap.parse_args(argv)
    write_from_gltf(a.input, a.output, meters_per_unit=0.01 if a.cm else 1.0, up_axis="Z" if a.z_up else "Y",
                    time_codes_per_second=a.fps)
    print(f"wrote {a.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
