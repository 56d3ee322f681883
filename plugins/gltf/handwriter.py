"""Add a skinned, animated hand to a glTF document (DESIGN.md section 7)."""
from __future__ import annotations

import numpy as np

from hoconv import so3
from hoconv.errors import InputError
from hoconv.hand import JOINT_INDEX, JOINTS, PARENTS, vertex_normals, weights_f32

from .document import GltfDocument

FLOAT, UBYTE, USHORT, UINT = 5126, 5121, 5123, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
SKIN_TONE = [0.80, 0.57, 0.45, 1.0]




def _unit_f32(v: np.ndarray) -> np.ndarray:
    v32 = v.astype(np.float32)
    return (v32 / np.linalg.norm(v32.astype(np.float64), axis=-1, keepdims=True)).astype(np.float32)




def add_hand(doc: GltfDocument, rig, motion, *, animation: str | None = None,
             extras: dict | None = None, path=None) -> dict:
    """Append joint nodes, mesh, skin, material and animation channels for ``rig`` + ``motion``
    (``motion=None``: the bind pose only, no animation and no hoconv record).

    Returns a dict of the new indices (nodes, mesh, skin, animation)."""
    j = doc.json
    nodes = j.setdefault("nodes", [])
    existing = {n.get("name") for n in nodes}
    side = rig.side
    names = [f"{side}_{name}" for name in JOINTS]
    group_name, mesh_name = f"hoconv_{side}_hand", f"{side}_hand_mesh"
    clash = [n for n in names + [group_name, mesh_name] if n in existing]
    if clash:
        raise InputError(f"already has a {side} hand (node {clash[0]!r}); convert the original asset "
                         f"instead", path)

    if motion is not None:
        t32 = np.asarray(motion.times, dtype=np.float64).astype(np.float32)
        if len(t32) < 1 or np.any(np.diff(t32) <= 0) or t32[0] < 0:
            raise InputError("hand motion times must be >= 0 and increase strictly (at float32 precision)", path)

    # -- nodes -----------------------------------------------------------------------------------
    base = len(nodes)
    wrist = JOINT_INDEX["wrist"]
    for k, joint in enumerate(JOINTS):
        node = {"name": names[k]}
        children = [base + c for c in range(26) if PARENTS[c] == k]
        if children:
            node["children"] = children
        tr = rig.rest_translations[k]
        q = so3.normalize(rig.rest_rotations[k])
        if np.any(tr != 0):
            node["translation"] = [float(x) for x in tr]
        if not np.allclose(q, [0, 0, 0, 1], atol=0):
            node["rotation"] = [float(x) for x in q]
        node["extras"] = {"hoconv": {"joint": joint}}
        nodes.append(node)
    nodes.append({"name": group_name, "children": [base + wrist],
                  "extras": {"hoconv": {"hand": side, "rig": rig.name}}})
    group = len(nodes) - 1

    # -- mesh --------------------------------------------------------------------------------------
    verts = np.asarray(rig.vertices, dtype=np.float64)
    faces = np.asarray(rig.faces, dtype=np.int64)
    pos = doc.add_accessor(verts.astype(np.float32), FLOAT, "VEC3", target=ARRAY_BUFFER, minmax=True)
    nrm = doc.add_accessor(_unit_f32(vertex_normals(verts, faces)), FLOAT, "VEC3", target=ARRAY_BUFFER)
    jnt = doc.add_accessor(np.asarray(rig.skin_joints).astype(np.uint8), UBYTE, "VEC4", target=ARRAY_BUFFER)
    wgt = doc.add_accessor(weights_f32(rig.skin_weights), FLOAT, "VEC4", target=ARRAY_BUFFER)
    itype = USHORT if len(verts) < 65535 else UINT
    idx = doc.add_accessor(faces.reshape(-1, 1), itype, "SCALAR", target=ELEMENT_ARRAY_BUFFER)
    j.setdefault("materials", []).append({
        "name": f"hoconv_{side}_skin",
        "pbrMetallicRoughness": {"baseColorFactor": SKIN_TONE, "metallicFactor": 0.0, "roughnessFactor": 0.65},
    })
    material = len(j["materials"]) - 1
    j.setdefault("meshes", []).append({
        "name": mesh_name,
        "primitives": [{"attributes": {"POSITION": pos, "NORMAL": nrm, "JOINTS_0": jnt, "WEIGHTS_0": wgt},
                        "indices": idx, "material": material, "mode": 4}],
    })
    mesh = len(j["meshes"]) - 1
    ibm = rig.inverse_binds()
    ibm = np.transpose(ibm, (0, 2, 1)).reshape(26, 16)  # column-major
    ibm[:, [3, 7, 11]] = 0.0
    ibm[:, 15] = 1.0
    ibm_acc = doc.add_accessor(ibm.astype(np.float32), FLOAT, "MAT4")
    j.setdefault("skins", []).append({"name": f"{side}_hand_skin", "joints": list(range(base, base + 26)),
                                      "inverseBindMatrices": ibm_acc, "skeleton": base + wrist})
    skin = len(j["skins"]) - 1
    nodes.append({"name": mesh_name, "mesh": mesh, "skin": skin})
    mesh_node = len(nodes) - 1

    scenes = j.setdefault("scenes", [])
    if not scenes:
        scenes.append({"nodes": []})
    scene = j.get("scene", 0)
    scenes[scene].setdefault("nodes", []).extend([group, mesh_node])

    # -- animation --------------------------------------------------------------------------------
    if motion is None:  # bind pose only (a rig file)
        return {"nodes": list(range(base, base + 26)), "group": group, "mesh_node": mesh_node,
                "mesh": mesh, "skin": skin, "animation": None}
    anims = j.setdefault("animations", [])
    names_a = [a.get("name") for a in anims]
    if animation is None and anims:
        target = 0
    elif animation is not None and animation in names_a:
        target = names_a.index(animation)
    else:
        anims.append({"name": animation or "hoconv_hand", "channels": [], "samplers": []})
        target = len(anims) - 1
    an = anims[target]
    an.setdefault("channels", [])
    an.setdefault("samplers", [])
    t_acc = doc.add_accessor(t32[:, None], FLOAT, "SCALAR", minmax=True)
    wt, wq, _ws = so3.decompose(np.asarray(motion.wrist))
    rots = np.array(motion.rotations, dtype=np.float64)
    rots[:, wrist] = wq
    rots = so3.continuous(so3.normalize(rots), axis=0)

    def channel(node: int, path_: str, values: np.ndarray):
        out = doc.add_accessor(values.astype(np.float32), FLOAT, "VEC4" if path_ == "rotation" else "VEC3")
        an["samplers"].append({"input": t_acc, "output": out, "interpolation": "LINEAR"})
        an["channels"].append({"sampler": len(an["samplers"]) - 1, "target": {"node": node, "path": path_}})

    channel(base + wrist, "translation", wt)
    for k in range(26):
        channel(base + k, "rotation", _unit_f32(rots[:, k]))

    # -- record -------------------------------------------------------------------------------------
    asset = j["asset"]
    ex = asset.get("extras")
    if ex is None:
        ex = asset["extras"] = {}
    if not isinstance(ex, dict):
        raise InputError("asset.extras is not an object, so hoconv cannot record its metadata", path)
    rec = dict(ex.get("hoconv") or {})
    rec.setdefault("hands", [])
    rec["hands"] = [h for h in rec["hands"] if h.get("side") != side] + [{
        "side": side, "rig": rig.name, "root": group_name, "mesh": mesh_name,
        "animation": an.get("name", f"#{target}"),
    }]
    if extras:
        rec.update(extras)
    ex["hoconv"] = rec
    return {"nodes": list(range(base, base + 26)), "group": group, "mesh_node": mesh_node,
            "mesh": mesh, "skin": skin, "animation": target}
