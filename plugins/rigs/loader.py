"""Load a user's own skinned glTF hand as a :class:`hoconv.hand.HandRig`.

``load_user_rig(path, joint_map=None)``:

1. reads the file (:func:`hoconv_plugins.gltf.document.load`) and its skins;
2. maps node names to the 26 OpenXR joints with a joint-name map (:mod:`.maps`; a shipped map
   name, a registered one, or a JSON file of the same format). Without ``joint_map`` every known
   map and side is tried and the one matching the most skin joints wins; a VRM file's own humanoid
   table (``VRMC_vrm`` 1.0 or ``VRM`` 0.x extension) counts as a map too. Names are compared after
   :func:`normalize_name`, so ``mixamorig:RightHand``, ``mixamorig_RightHand`` and ``RightHand``
   are the same;
3. needs the essential joints (wrist and three joints per finger: thumb metacarpal, proximal,
   distal; the others proximal, intermediate, distal) and synthesises the rest: the palm halfway
   between the wrist and the middle proximal joint, finger metacarpals 15 % of the way from the
   wrist to the proximal joint, tips on the finger pads (a ray from 65 % along the distal bone
   towards the palm side onto the user's mesh; extrapolated from the distal bone if it misses);
4. re-expresses everything in rig space (wrist at the origin, fingers along -Z, back of the hand
   +Y), derives joint frames and DOF axes from the geometry (:mod:`.geometry`) with the default
   anatomical limits, detects the side from the names (or, if they do not tell, the geometry);
5. moves the skin weights onto the 26 joints (a user bone that is not mapped gives its weight to
   its nearest mapped ancestor; bones outside the hand to the wrist; tips and palm carry none),
   keeps the vertices that mostly follow the hand (a full-body mesh is cut at the wrist) and at
   most four influences per vertex.

Problems are :class:`hoconv.errors.RigError` with a one-line message naming the file.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from hoconv import so3
from hoconv.errors import InputError, RigError
from hoconv.hand import FINGERS, JOINT_INDEX, JOINTS, PARENTS, HandRig, finger_chain

from . import geometry as geo
from .skinning import top4

LONG = FINGERS[1:]
#: joints a user rig must have (the rest can be synthesised)
ESSENTIAL: tuple[str, ...] = ("wrist", "thumb_metacarpal", "thumb_proximal", "thumb_distal",
                              *(f"{f}_{p}" for f in LONG for p in ("proximal", "intermediate", "distal")))
#: where a synthesised finger metacarpal joint sits on the wrist -> proximal line
METACARPAL_FRACTION = 0.15
#: where the pad ray starts along the distal phalanx
PAD_FRACTION = 0.65
#: distal phalanx length (to the fingertip) estimated from the parent bone when no end is known
DISTAL_FROM_PARENT = {"thumb": 0.9, "index": 0.85, "middle": 0.8, "ring": 0.8, "little": 0.85}
#: vertices whose weight on hand bones is below this are not part of the hand
HAND_WEIGHT = 0.5

# VRM 0.x thumb bones are named one step further out than VRM 1.0's
_VRM0_THUMB = {"thumb_metacarpal": "ThumbProximal", "thumb_proximal": "ThumbIntermediate",
               "thumb_distal": "ThumbDistal"}


def normalize_name(name) -> str:
    """Node name as compared with map entries: without a namespace prefix (``ns:``), a
    ``mixamorig_`` prefix or a Blender ``.001`` suffix, lower case, letters and digits only."""
    s = str(name or "")
    s = re.sub(r"\.\d{3}$", "", s)
    s = s.rsplit(":", 1)[-1]
    s = re.sub(r"^mixamorig\d*_", "", s, flags=re.IGNORECASE)
    return re.sub(r"[^0-9a-z]", "", s.lower())


# ---------------------------------------------------------------------------------------------
# maps
# ---------------------------------------------------------------------------------------------
def known_maps() -> dict[str, Path]:
    """{name: path} of the shipped maps and of the maps other plugins register."""
    from . import joint_map_paths

    out = dict(joint_map_paths())
    try:
        from hoconv.rig import joint_maps

        for k, v in joint_maps().items():
            out.setdefault(k, Path(v))
    except Exception:  # noqa: BLE001 - the plugin manager is optional here
        pass
    return out


def read_map(spec, path_for_errors=None) -> dict:
    """A joint map (dict) from a map name or a JSON file path, checked."""
    maps = known_maps()
    p = maps.get(str(spec)) if not isinstance(spec, dict) else None
    if isinstance(spec, dict):
        data = spec
        where = "joint map"
    else:
        if p is None:
            p = Path(spec)
            if not p.is_file():
                raise RigError(f"unknown joint map {str(spec)!r} (known: {', '.join(sorted(maps))}; "
                               f"or give a JSON file)", path_for_errors)
        where = str(p)
        try:
            data = json.loads(Path(p).read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise RigError(f"cannot read joint map {where}: {e}", path_for_errors) from None
    sides = data.get("sides") if isinstance(data, dict) else None
    if not isinstance(sides, dict) or not sides or not all(
            s in ("right", "left") and isinstance(t, dict) for s, t in sides.items()):
        raise RigError(f"joint map {where} needs \"sides\": {{\"right\": {{joint: node}}, "
                       f"\"left\": {{...}}}}", path_for_errors)
    for s, table in sides.items():
        bad = [j for j in table if j not in JOINT_INDEX]
        if bad:
            raise RigError(f"joint map {where}: {bad[0]!r} is not an OpenXR joint name", path_for_errors)
    data = dict(data)
    data.setdefault("name", Path(where).stem if where != "joint map" else "custom")
    data.setdefault("tips", "end")
    data.setdefault("frames", "geometry")
    return data


def _vrm_tables(tree: dict) -> dict[str, dict[str, int]]:
    """{side: {joint: node index}} from a VRM file's own humanoid table, if any."""
    ext = tree.get("extensions") or {}
    out: dict[str, dict[str, int]] = {}
    bones: dict[str, int] = {}
    vrm0 = False
    h = (ext.get("VRMC_vrm") or {}).get("humanoid", {}).get("humanBones") if isinstance(ext.get("VRMC_vrm"), dict) else None
    if isinstance(h, dict):
        bones = {k: v.get("node") for k, v in h.items() if isinstance(v, dict) and isinstance(v.get("node"), int)}
    else:
        h0 = (ext.get("VRM") or {}).get("humanoid", {}).get("humanBones") if isinstance(ext.get("VRM"), dict) else None
        if isinstance(h0, list):
            bones = {b.get("bone"): b.get("node") for b in h0 if isinstance(b, dict) and isinstance(b.get("node"), int)}
            vrm0 = True
    if not bones:
        return out
    from .maps import _vrm1

    for side in ("right", "left"):
        table = {}
        for joint, bone in _vrm1(side).items():
            if vrm0 and joint in _VRM0_THUMB:
                bone = side + _VRM0_THUMB[joint]
            if bone in bones:
                table[joint] = bones[bone]
        if table:
            out[side] = table
    return out


def _match(table: dict, norm_index: dict[str, list[int]], raw_index: dict[str, list[int]],
           skin_nodes: set) -> dict[str, int]:
    out = {}
    for joint, node_name in table.items():
        hits = raw_index.get(str(node_name)) or norm_index.get(normalize_name(node_name)) or []
        if not hits:
            continue
        in_skin = [h for h in hits if h in skin_nodes]
        out[joint] = (in_skin or hits)[0]
    return out


# ---------------------------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------------------------
def _load_doc(path: Path):
    from hoconv_plugins.gltf.document import load

    try:
        return load(path)
    except RigError:
        raise
    except InputError as e:
        raise RigError(e.message, path) from None


def _pick_mapping(doc, path: Path, joint_map, side):
    tree = doc.json
    nodes = tree.get("nodes") or []
    skins = tree.get("skins") or []
    skin_nodes = {j for s in skins for j in s.get("joints", [])}
    raw_index: dict[str, list[int]] = {}
    norm_index: dict[str, list[int]] = {}
    for i, n in enumerate(nodes):
        name = n.get("name")
        if name is None:
            continue
        raw_index.setdefault(str(name), []).append(i)
        norm_index.setdefault(normalize_name(name), []).append(i)
    if joint_map is not None:
        maps = [read_map(joint_map, path)]
    else:
        maps = []
        for name in sorted(known_maps()):
            try:
                maps.append(read_map(name, path))
            except RigError:  # a broken third-party map must not stop the others
                continue
    cands = []
    for m in maps:
        for s, table in sorted(m["sides"].items()):
            matched = _match(table, norm_index, raw_index, skin_nodes)
            cands.append((m, s, matched, False))
    if joint_map is None or (isinstance(joint_map, str) and joint_map == "vrm1"):
        vrm = _vrm_tables(tree)
        for s, table in sorted(vrm.items()):
            m = dict(read_map("vrm1", path)) if "vrm1" in known_maps() else {
                "name": "vrm1", "tips": "end", "frames": "geometry", "sides": {}}
            m["name"] = "vrm (humanoid extension)"
            cands.append((m, s, dict(table), True))

    def score(c):
        m, s, matched, ext = c
        ess = sum(j in matched for j in ESSENTIAL)
        in_skin = sum(n in skin_nodes for n in matched.values())
        return (ess, in_skin, len(matched), s == side, ext, s == "right")

    cands.sort(key=score, reverse=True)
    best = cands[0] if cands else None
    if best is None or not best[2]:
        tried = ", ".join(sorted({c[0]["name"] for c in cands})) or "none"
        raise RigError(f"no node names match a joint map (tried: {tried}); name the map with "
                       f"joint_map / --joint-map", path)
    m, s, matched, _ = best
    # names that are the same for both sides do not tell the side: ask the geometry
    other = [c for c in cands if c[0] is m and c[1] != s]
    ambiguous = bool(other) and other[0][2] == matched
    if not ambiguous and len(m["sides"]) == 1 and not best[3]:
        ambiguous = True
    missing = [j for j in ESSENTIAL if j not in matched]
    if missing:
        raise RigError(f"joint map {m['name']!r} ({s}) matches {len(ESSENTIAL) - len(missing)} of the "
                       f"{len(ESSENTIAL)} essential hand joints; missing: {', '.join(missing)}", path)
    return m, s, matched, ambiguous


def _rest_world(doc) -> np.ndarray:
    from hoconv_plugins.gltf.animation import world_matrices

    n = len(doc.json.get("nodes") or [])
    return world_matrices(doc, list(range(n)), [0.0], [])[:, 0]


def _skinned_mesh(doc, path: Path, skin_index: int, world: np.ndarray):
    """(vertices (V, 3) rest pose, world; faces (F, 3); joints (V, K) skin-joint slots; weights)."""
    tree = doc.json
    skin = tree["skins"][skin_index]
    joints = skin["joints"]
    if "inverseBindMatrices" in skin:
        ibm = doc.read_accessor(skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
    else:
        ibm = np.tile(np.eye(4), (len(joints), 1, 1))
    skin_m = world[joints] @ ibm[: len(joints)]
    all_v, all_f, all_j, all_w = [], [], [], []
    base = 0
    for n in tree.get("nodes") or []:
        if n.get("skin") != skin_index or "mesh" not in n:
            continue
        for prim in tree["meshes"][n["mesh"]]["primitives"]:
            attr = prim.get("attributes", {})
            if prim.get("mode", 4) != 4 or "POSITION" not in attr or "JOINTS_0" not in attr \
                    or "WEIGHTS_0" not in attr:
                continue
            v = doc.read_accessor(attr["POSITION"])
            js, ws = [], []
            k = 0
            while f"JOINTS_{k}" in attr and f"WEIGHTS_{k}" in attr:
                js.append(doc.read_accessor(attr[f"JOINTS_{k}"], normalize=False).astype(np.int64))
                ws.append(doc.read_accessor(attr[f"WEIGHTS_{k}"]))
                k += 1
            jj = np.concatenate(js, axis=1)
            ww = np.concatenate(ws, axis=1)
            if jj.size and (jj.max() >= len(joints) or jj.min() < 0):
                raise RigError(f"a skinned primitive uses joint {int(jj.max())} of a skin with "
                               f"{len(joints)} joints", path)
            if "indices" in prim:
                f = doc.read_accessor(prim["indices"], normalize=False).reshape(-1).astype(np.int64)
            else:
                f = np.arange(len(v), dtype=np.int64)
            f = f[: len(f) // 3 * 3].reshape(-1, 3)
            m = np.einsum("vk,vkij->vij", ww, skin_m[jj])
            vw = np.einsum("vij,vj->vi", m[:, :3, :3], v) + m[:, :3, 3]
            all_v.append(vw)
            all_f.append(f + base)
            all_j.append(jj)
            all_w.append(ww)
            base += len(v)
    if not all_v:
        raise RigError("no triangle mesh with JOINTS_0/WEIGHTS_0 uses the hand's skin", path)
    kmax = max(j.shape[1] for j in all_j)
    pad = lambda a, fill: np.pad(a, ((0, 0), (0, kmax - a.shape[1])), constant_values=fill)  # noqa: E731
    return (np.concatenate(all_v), np.concatenate(all_f), np.concatenate([pad(j, 0) for j in all_j]),
            np.concatenate([pad(w, 0.0) for w in all_w]))


def _side_from_geometry(p: dict) -> str:
    """'right' or 'left' from chirality: with n = (little - index) x (middle - wrist), a right
    hand's thumb and fingertips lie on the -n (palm) side."""
    w = p["wrist"]
    n = np.cross(p["little_proximal"] - p["index_proximal"], p["middle_proximal"] - w)
    score = -np.dot(p["thumb_distal"] - 0.5 * (p["index_proximal"] + w), n)
    for f in LONG:
        score -= 0.25 * np.dot(p[f"{f}_distal"] - p[f"{f}_proximal"], n)
    return "right" if score >= 0 else "left"


def load_user_rig(path, joint_map=None, *, side: str | None = None, name: str | None = None) -> HandRig:
    """A HandRig from a user's skinned glTF hand (see the module docstring). ``joint_map``: a
    map name (``openxr``, ``vrm1``, ``mixamo``, ...) or a JSON path; None tries them all.
    ``side``: which hand to take when the file has both (default: the better match, else right)."""
    path = Path(path)
    doc = _load_doc(path)
    tree = doc.json
    if not tree.get("skins"):
        raise RigError("has no skin: a hand rig must be a skinned mesh (glTF skins with "
                       "JOINTS_0/WEIGHTS_0)", path)
    m, side_found, matched, ambiguous = _pick_mapping(doc, path, joint_map, side)
    nodes = tree.get("nodes") or []
    skins = tree["skins"]
    skin_index = max(range(len(skins)), key=lambda i: (
        sum(n in set(skins[i].get("joints", [])) for n in matched.values()), -i))
    skin_joints = skins[skin_index].get("joints", [])
    if not any(n in set(skin_joints) for n in matched.values()):
        raise RigError("the hand joints found by name are not joints of any skin", path)
    world = _rest_world(doc)
    t_w, q_w, _ = so3.decompose(world)
    pos_w = {j: t_w[n] for j, n in matched.items()}

    # -- rig space ----------------------------------------------------------------------------
    wrist = pos_w["wrist"]
    length = float(np.linalg.norm(pos_w["middle_proximal"] - wrist))
    if not 0.01 <= length <= 1.0:
        raise RigError(f"the wrist is {length:.4g} m from the middle finger's proximal joint; a hand "
                       f"should be 1 cm..1 m (is the file in metres?)", path)
    for j in ESSENTIAL[1:]:
        parent = JOINTS[PARENTS[JOINT_INDEX[j]]]
        ref = pos_w.get(parent, wrist)
        if np.linalg.norm(pos_w[j] - ref) < 1e-6 * length:
            raise RigError(f"joint {j!r} ({nodes[matched[j]].get('name')!r}) sits on its parent", path)
    side_geo = _side_from_geometry(pos_w)
    hand_side = side_geo if ambiguous else side_found
    z = geo.unit(wrist - pos_w["middle_proximal"])
    n0 = np.cross(pos_w["little_proximal"] - pos_w["index_proximal"], pos_w["middle_proximal"] - wrist)
    dorsal = n0 if hand_side == "right" else -n0
    y = geo.unit(dorsal - np.dot(dorsal, z) * z)
    x = np.cross(y, z)
    R = np.stack([x, y, z], axis=1)  # rig -> world rotation

    def to_rig(p):
        return (np.asarray(p) - wrist) @ R

    pos = {j: to_rig(p) for j, p in pos_w.items()}
    # -- mesh ---------------------------------------------------------------------------------
    verts_w, faces, sj_user, sw_user = _skinned_mesh(doc, path, skin_index, world)
    verts = to_rig(verts_w)
    par = np.full(len(nodes), -1, dtype=np.int64)
    for i, n in enumerate(nodes):
        for c in n.get("children", []):
            par[c] = i
    node_joint = {n: j for j, n in matched.items()}
    wrist_node = matched["wrist"]

    def target(node: int) -> tuple[str, bool]:
        """(26-joint that takes this user bone's weight, whether the bone is part of the hand)."""
        k = node
        while k >= 0 and k not in node_joint:
            k = int(par[k])
        if k < 0:
            return "wrist", False
        j = node_joint[k]
        return j, True

    targets, in_hand = [], []
    for node in skin_joints:
        j, inside = target(node)
        if j == "palm":
            j = "wrist"
        elif j.endswith("_tip"):
            j = finger_chain(j.split("_")[0])[-2]
        elif j not in geo.WEIGHTED_JOINTS:
            j = "wrist"
        targets.append(JOINT_INDEX[j])
        in_hand.append(inside or node == wrist_node)
    targets = np.array(targets, dtype=np.int64)
    hand_w = (sw_user * np.array(in_hand, dtype=np.float64)[sj_user]).sum(axis=1)
    total = sw_user.sum(axis=1)
    keep = hand_w >= HAND_WEIGHT * np.maximum(total, 1e-12)
    fkeep = keep[faces].all(axis=1)
    if not fkeep.any():
        raise RigError("no skin triangles are weighted to the hand bones", path)
    used = np.zeros(len(verts), dtype=bool)
    used[faces[fkeep]] = True
    remap = np.full(len(verts), -1, dtype=np.int64)
    remap[used] = np.arange(int(used.sum()))
    faces = remap[faces[fkeep]]
    verts = verts[used]
    dense = np.zeros((len(verts), 26))
    rows = np.repeat(np.arange(len(verts)), sj_user.shape[1])
    np.add.at(dense, (rows, targets[sj_user[used]].ravel()), sw_user[used].ravel())
    empty = dense.sum(axis=1) <= 0
    dense[empty, JOINT_INDEX["wrist"]] = 1.0
    sj, sw = top4(dense)

    # -- complete the skeleton ----------------------------------------------------------------
    synthesised = []
    up = np.array([0.0, 1.0, 0.0])
    radial = geo.radial_dir(hand_side)
    if "palm" not in pos:
        pos["palm"] = 0.5 * (pos["wrist"] + pos["middle_proximal"])
        synthesised.append("palm")
    for f in LONG:
        j = f"{f}_metacarpal"
        if j not in pos:
            pos[j] = pos["wrist"] + METACARPAL_FRACTION * (pos[f"{f}_proximal"] - pos["wrist"])
            synthesised.append(j)
    frames_from_nodes = m.get("frames") == "openxr"
    rot = np.zeros((26, 3, 3))
    node_rot = {j: R.T @ so3.to_matrix(q_w[n]) for j, n in matched.items()}

    def set_frame(j, bone_dir, dorsal_ref):
        if frames_from_nodes and j in node_rot:
            rot[JOINT_INDEX[j]] = node_rot[j]
        else:
            rot[JOINT_INDEX[j]] = geo.frame(bone_dir, dorsal_ref)

    rot[JOINT_INDEX["wrist"]] = np.eye(3)
    set_frame("palm", pos["middle_proximal"] - pos["wrist"], up)
    ends = {}
    for f in FINGERS:
        chain = finger_chain(f)
        distal, tip = chain[-2], chain[-1]
        parent = chain[-3]
        pad_given = m.get("tips") == "pad" and tip in pos
        if tip in pos and not pad_given:
            ends[f] = pos[tip]
        else:
            d = geo.unit(pos[distal] - pos[parent])
            ends[f] = pos[distal] + DISTAL_FROM_PARENT[f] * np.linalg.norm(pos[distal] - pos[parent]) * d
        bones = chain[:-1]
        for a, b in zip(bones, bones[1:] + [None]):
            direction = (pos[b] if b is not None else ends[f]) - pos[a]
            ref = geo.thumb_dorsal(direction, up, radial) if f == "thumb" else up
            set_frame(a, direction, ref)
        rot[JOINT_INDEX[tip]] = rot[JOINT_INDEX[distal]]
    tip_normals = np.zeros((5, 3))
    pad_misses = []
    for k, f in enumerate(FINGERS):
        chain = finger_chain(f)
        distal, tip = chain[-2], chain[-1]
        if m.get("tips") == "pad" and tip in pos:
            p = pos[tip]
            palmar = -rot[JOINT_INDEX[distal]][:, 1]
            hit = geo.raycast(verts, faces, p - 0.002 * palmar, palmar, max_dist=0.004)
            tip_normals[k] = geo.surface_normal_at(verts, faces, hit[1], hit[0]) if hit else palmar
            continue
        seg = ends[f] - pos[distal]
        lseg = float(np.linalg.norm(seg))
        origin = pos[distal] + PAD_FRACTION * seg
        palmar = -rot[JOINT_INDEX[distal]][:, 1]
        hit = geo.raycast(verts, faces, origin, palmar, max_dist=lseg)
        if hit is not None:
            pos[tip] = hit[0]
            tip_normals[k] = geo.surface_normal_at(verts, faces, hit[1], hit[0])
        else:
            pos[tip] = origin + 0.3 * lseg * palmar
            tip_normals[k] = palmar
            pad_misses.append(f)
        if tip not in matched:
            synthesised.append(tip)
    worldm = np.tile(np.eye(4), (26, 1, 1))
    worldm[:, :3, :3] = rot
    for j, p in pos.items():
        worldm[JOINT_INDEX[j], :3, 3] = p
    trans, rmat = geo.local_from_world(worldm)
    quats = so3.normalize(so3.from_matrix(rmat))
    dofs = geo.default_dofs(rot, hand_side)
    stem = path.stem
    rig_name = name or (stem if stem.endswith(f"_{hand_side}") else f"{stem}_{hand_side}")
    meta = {"map": m["name"], "matched": {j: nodes[n].get("name") for j, n in sorted(matched.items())},
            "synthesised": synthesised, "pad_ray_missed": pad_misses,
            "side_from": "geometry" if ambiguous else "names", "source": str(path)}
    return HandRig(name=rig_name, side=hand_side, rest_translations=trans, rest_rotations=quats,
                   dofs=dofs, vertices=verts, faces=faces, skin_joints=sj, skin_weights=sw,
                   tip_normals=tip_normals,
                   description=f"user rig from {path.name} ({m['name']} joint names, {hand_side} hand)",
                   file=str(path), meta=meta)
