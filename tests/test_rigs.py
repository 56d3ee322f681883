"""Built-in hand rigs (hoconv_plugins.rigs): bundled rig files, mirroring, rig I/O, user rigs."""
from __future__ import annotations

import io
import json
import contextlib
from pathlib import Path

import numpy as np
import pytest
import trimesh

from hoconv import so3
from hoconv.errors import RigError
from hoconv.hand import FINGERS, JOINT_INDEX, JOINTS, PARENTS, TOPO_ORDER, dof_layout, finger_chain
from hoconv.rig import joint_maps, list_rigs, load_rig
from hoconv_plugins.gltf.document import load as load_gltf
from hoconv_plugins.gltf.document import new_document, write_glb
from hoconv_plugins.rigs import data_dir, geometry as geo
from hoconv_plugins.rigs.io import load_rig_files, save_rig
from hoconv_plugins.rigs.loader import load_user_rig, normalize_name
from hoconv_plugins.rigs.maps import _mixamo, _vrm1

from golden import assert_rebuilt
from hoconv_plugins.rigs.mirror import mirror_rig

BUNDLED = ("adult_right", "adult_left", "small_right", "small_left")
RIGS = data_dir()
FLOAT, UBYTE, USHORT, UINT = 5126, 5121, 5123, 5125


@pytest.fixture(scope="module")
def rigs():
    return {name: load_rig(name) for name in BUNDLED}


def lbs(rig, joint_world):
    """Linear blend skinning (same maths as HandRig.skin, indices cast to int)."""
    skin_m = np.asarray(joint_world) @ rig.inverse_binds()
    sj = np.asarray(rig.skin_joints).astype(np.int64)
    m = np.einsum("vk,vkij->vij", rig.skin_weights, skin_m[sj])
    return np.einsum("vij,vj->vi", m[:, :3, :3], rig.vertices) + m[:, :3, 3]


def posed(rig, angles):
    """(26, 4, 4) joint world transforms with the wrist at rest and finger DOF ``angles``."""
    w = JOINT_INDEX["wrist"]
    wrist = so3.compose(rig.rest_translations[w], rig.rest_rotations[w])
    return rig.world(wrist[None], rig.local_rotations(np.asarray(angles)[None]))[0]


def faces_of(rig):
    return np.asarray(rig.faces).astype(np.int64)


def some_angles(rig, fraction=0.6):
    rng = np.random.default_rng(7)
    lo = np.array([d.lower for d in rig.dofs])
    hi = np.array([d.upper for d in rig.dofs])
    return rng.uniform(lo, hi) * fraction


def assert_same_rig(a, b, weight_tol=0.0):
    """Equal rigs (arrays bit for bit; weights within ``weight_tol``: writing renormalises them
    in float32)."""
    assert (a.name, a.side, a.description) == (b.name, b.side, b.description)
    for f in ("rest_translations", "rest_rotations", "vertices", "faces", "skin_joints", "tip_normals"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    np.testing.assert_allclose(a.skin_weights, b.skin_weights, rtol=0, atol=weight_tol)
    assert a.dofs == b.dofs


# ---------------------------------------------------------------------------------------------
# registry and CLI
# ---------------------------------------------------------------------------------------------
def test_bundled_rigs_are_registered_with_their_files():
    entries = {e.name: e for e in list_rigs()}
    assert set(BUNDLED) <= set(entries)
    for name in BUNDLED:
        e = entries[name]
        assert e.side == name.rsplit("_", 1)[1]
        assert Path(e.file).is_file() and Path(e.file).suffix == ".glb"
        assert e.description and e.anatomy["hand_length"] > 0.1


def test_cli_rigs_json_lists_name_side_file():
    from hoconv.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["rigs", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(out.getvalue())}
    assert {"adult_right", "small_left"} <= set(rows)
    assert rows["small_left"]["side"] == "left"
    assert rows["small_left"]["file"].endswith("small_left.glb")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["rigs"]) == 0
    assert "adult_right" in out.getvalue()


def test_joint_maps_are_registered():
    maps = joint_maps()
    assert {"openxr", "vrm1", "mixamo"} <= set(maps)
    for p in maps.values():
        data = json.loads(Path(p).read_text())
        assert set(data["sides"]) == {"right", "left"}
        assert all(j in JOINT_INDEX for s in data["sides"].values() for j in s)


def test_loading_a_rig_twice_is_cached_and_fast():
    import time

    from hoconv_plugins.rigs.io import load_rig_files as uncached

    t = time.perf_counter()
    uncached(RIGS / "adult_right.json")
    assert time.perf_counter() - t < 0.3
    assert load_rig("adult_right") is load_rig("adult_right")


# ---------------------------------------------------------------------------------------------
# bundled rigs
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_rig_skeleton_and_dofs(rigs, name):
    rig = rigs[name]
    assert rig.name == name and rig.side == name.split("_")[1]
    assert rig.node_names == [f"{rig.side}_{j}" for j in JOINTS]
    world = rig.rest_world()
    w = JOINT_INDEX["wrist"]
    np.testing.assert_allclose(world[w], np.eye(4), atol=1e-12)
    # fingers along -Z, back of the hand +Y, thumb on the -X side of a right hand
    pos = world[:, :3, 3]
    assert pos[JOINT_INDEX["middle_tip"], 2] < -0.12
    sx = 1.0 if rig.side == "right" else -1.0
    assert sx * pos[JOINT_INDEX["thumb_tip"], 0] < -0.03
    assert sx * pos[JOINT_INDEX["little_proximal"], 0] > 0.02
    # frames: -Z along the bone towards the child, +Y dorsal, right-handed
    for j, p in enumerate(PARENTS):
        r = world[j, :3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-9)
        assert np.linalg.det(r) > 0.999
        if p >= 0 and JOINTS[j] not in ("palm",) and not JOINTS[j].endswith("_tip") and JOINTS[p] != "wrist":
            bone = pos[j] - pos[p]
            assert np.dot(-world[p, :3, 2], bone) / np.linalg.norm(bone) > 0.999, JOINTS[j]
    for f in FINGERS[1:]:
        assert world[JOINT_INDEX[f"{f}_proximal"], 1, 1] > 0.99  # Y up (dorsal)
    # palm centre between wrist and middle proximal
    np.testing.assert_allclose(pos[JOINT_INDEX["palm"]], 0.5 * pos[JOINT_INDEX["middle_proximal"]], atol=1e-9)
    # 20 DOFs in dof_layout order with sane limits
    assert [(d.joint, d.kind) for d in rig.dofs] == dof_layout()
    for d in rig.dofs:
        assert np.isclose(np.linalg.norm(d.axis), 1.0)
        assert -np.radians(30) <= d.lower <= 0.0 <= d.upper <= np.radians(110), d
        assert d.upper - d.lower >= np.radians(25)
    lim = {(d.joint, d.kind): (np.degrees(d.lower), np.degrees(d.upper)) for d in rig.dofs}
    assert lim[("index_proximal", "flex")] == pytest.approx((-20, 90))
    assert lim[("index_intermediate", "flex")] == pytest.approx((0, 105))
    assert lim[("index_distal", "flex")] == pytest.approx((0, 80))


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_mesh_is_closed_and_skin_weights_are_valid(rigs, name):
    rig = rigs[name]
    mesh = trimesh.Trimesh(rig.vertices, faces_of(rig), process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0  # outward normals
    assert len(mesh.split(only_watertight=False)) == 1
    assert 4000 <= len(rig.vertices) <= 15000
    sj = np.asarray(rig.skin_joints).astype(np.int64)
    assert rig.skin_joints.shape == rig.skin_weights.shape == (len(rig.vertices), 4)
    np.testing.assert_allclose(rig.skin_weights.sum(axis=1), 1.0, atol=1e-6)
    assert (rig.skin_weights >= 0).all()
    # the palm and tip joints carry no weight
    for j in ["palm"] + [f"{f}_tip" for f in FINGERS]:
        assert rig.skin_weights[sj == JOINT_INDEX[j]].sum() == 0.0
    # each phalanx's skin is dominated by the joint that moves it
    world = rig.rest_world()
    pos = world[:, :3, 3]
    dom = sj[np.arange(len(sj)), np.argmax(rig.skin_weights, axis=1)]
    segs = []
    for f in FINGERS:
        chain = finger_chain(f)
        bones = chain[1:-1]
        for j in bones:
            a = pos[JOINT_INDEX[j]]
            child = chain[chain.index(j) + 1]
            axis = -world[JOINT_INDEX[j], :3, 2]
            b = pos[JOINT_INDEX[child]] if not child.endswith("_tip") else a + axis * (
                np.dot(pos[JOINT_INDEX[child]] - a, axis) / 0.65)
            segs.append((j, a, b))

    def seg_dist(a, b):
        ab = b - a
        t = (rig.vertices - a) @ ab / (ab @ ab)
        return np.linalg.norm(rig.vertices - (a + np.clip(t, 0, 1)[:, None] * ab), axis=1), t

    dists = np.stack([seg_dist(a, b)[0] for _, a, b in segs], axis=1)
    nearest = np.argmin(dists, axis=1)
    for k, (j, a, b) in enumerate(segs):
        d, t = seg_dist(a, b)
        band = (nearest == k) & (t > 0.45) & (t < 0.75)
        own = band & (d < 1.2 * d[band].min())  # the phalanx's own skin, not the web
        assert own.sum() > 20, j
        assert np.all(dom[own] == JOINT_INDEX[j]), j
    # blending across joints: skin at a PIP joint is shared by both phalanges
    pip = pos[JOINT_INDEX["middle_intermediate"]]
    near_pip = np.linalg.norm(rig.vertices - pip, axis=1) < 0.011
    w_prox = np.where(sj == JOINT_INDEX["middle_proximal"], rig.skin_weights, 0).sum(axis=1)
    assert np.any((w_prox[near_pip] > 0.25) & (w_prox[near_pip] < 0.75))


@pytest.mark.parametrize("name", BUNDLED)
def test_tips_sit_on_the_finger_pads(rigs, name):
    rig = rigs[name]
    world = rig.rest_world()
    tips = np.array([world[JOINT_INDEX[f"{f}_tip"], :3, 3] for f in FINGERS])
    dist = geo.point_triangle_distance(tips, rig.vertices, faces_of(rig))
    assert np.all(dist < 0.3e-3), dist
    for k, f in enumerate(FINGERS):
        distal = world[JOINT_INDEX[finger_chain(f)[-2]]]
        rel = distal[:3, :3].T @ (tips[k] - distal[:3, 3])
        assert rel[1] < -0.004  # palm side of the distal bone
        assert -rel[2] > 0.008  # well along the distal phalanx
        n = rig.tip_normals[k]
        assert np.isclose(np.linalg.norm(n), 1.0)
        assert np.dot(n, -distal[:3, 1]) > 0.8  # faces out of the pad
    assert rig.tip_normals.shape == (5, 3)


def test_left_rigs_are_exact_mirrors(rigs):
    for base in ("adult", "small"):
        right, left = rigs[f"{base}_right"], rigs[f"{base}_left"]
        m = np.array([-1.0, 1.0, 1.0])
        np.testing.assert_allclose(left.rest_world()[:, :3, 3], right.rest_world()[:, :3, 3] * m, atol=1e-6)
        np.testing.assert_array_equal(left.vertices, right.vertices * m)
        np.testing.assert_array_equal(left.faces, right.faces[:, [0, 2, 1]])
        np.testing.assert_allclose(left.tip_normals, right.tip_normals * m, atol=1e-12)
        assert trimesh.Trimesh(left.vertices, faces_of(left), process=False).volume > 0
        # the same DOF angles give the mirrored pose (joints and skin)
        a = some_angles(right)
        pr, pl = posed(right, a), posed(left, a)
        np.testing.assert_allclose(pl[:, :3, 3], pr[:, :3, 3] * m, atol=1e-6)
        np.testing.assert_allclose(lbs(left, pl), lbs(right, pr) * m, atol=1e-6)
        assert mirror_rig(right).dofs == left.dofs


def test_positive_flexion_curls_towards_the_palm_and_abduction_spreads(rigs):
    for rig in rigs.values():
        sx = 1.0 if rig.side == "right" else -1.0
        idx = rig.dof_index()
        rest = posed(rig, np.zeros(20))[:, :3, 3]
        for f in FINGERS:
            root = "thumb_metacarpal" if f == "thumb" else f"{f}_proximal"
            a = np.zeros(20)
            a[idx[f"{root}.flex"]] = np.radians(45)
            tip = posed(rig, a)[JOINT_INDEX[f"{f}_tip"], :3, 3]
            moved = tip - rest[JOINT_INDEX[f"{f}_tip"]]
            if f == "thumb":
                assert sx * moved[0] > 0.01  # across the palm, towards the little finger
            else:
                assert moved[1] < -0.02  # towards the palm (-Y)
            a = np.zeros(20)
            a[idx[f"{root}.abduct"]] = np.radians(15)
            moved = posed(rig, a)[JOINT_INDEX[f"{f}_tip"], :3, 3] - rest[JOINT_INDEX[f"{f}_tip"]]
            if f in ("index", "middle"):
                assert sx * moved[0] < -0.01  # towards the thumb
            elif f in ("ring", "little"):
                assert sx * moved[0] > 0.01
            else:
                assert moved[1] < -0.005  # palmar abduction


def test_anatomies_differ(rigs):
    big, small = rigs["adult_right"].anatomy(), rigs["small_right"].anatomy()
    assert big["hand_length"] > 1.1 * small["hand_length"]
    # the small hand is slender: narrower palm and relatively longer fingers
    assert small["palm_width"] / small["hand_length"] < 0.95 * big["palm_width"] / big["hand_length"]
    data = {n: json.loads((RIGS / f"{n}.json").read_text()) for n in ("adult_right", "small_right")}
    skin_big, skin_small = data["adult_right"]["anatomy"]["skin"], data["small_right"]["anatomy"]["skin"]
    assert skin_big["hand_length"] == pytest.approx(0.190, abs=0.002)
    assert skin_small["hand_length"] == pytest.approx(0.155, abs=0.002)
    assert (skin_small["middle_finger_length"] / skin_small["hand_length"]
            > skin_big["middle_finger_length"] / skin_big["hand_length"])


def test_rig_json_describes_dofs_and_tips():
    data = json.loads((RIGS / "adult_right.json").read_text())
    assert data["schema"] == "hoconv.rig" and data["schema_version"] == 1
    assert data["file"] == "adult_right.glb" and data["side"] == "right"
    assert len(data["dofs"]) == 20
    d0 = data["dofs"][0]
    assert d0["lower_deg"] == pytest.approx(np.degrees(d0["lower"]))
    assert set(data["tips"]) == set(FINGERS)
    doc = load_gltf(RIGS / "adult_right.glb")
    names = [n.get("name") for n in doc.json["nodes"]]
    assert all(f"right_{j}" in names for j in JOINTS)


def test_rebuilding_gives_the_committed_bytes(tmp_path):
    from hoconv_plugins.rigs.build import build

    build(tmp_path, only=["small_right", "small_left"], log=lambda *_: None)
    for name in ("small_right.glb", "small_right.json", "small_left.glb", "small_left.json"):
        assert_rebuilt(tmp_path / name, RIGS / name)
    for p in sorted((RIGS / "maps").glob("*.json")):
        assert_rebuilt(tmp_path / "maps" / p.name, p)


# ---------------------------------------------------------------------------------------------
# I/O and mirroring
# ---------------------------------------------------------------------------------------------
def test_mirror_twice_is_identity(rigs):
    for name in ("adult_right", "small_left"):
        r = rigs[name]
        m = mirror_rig(r)
        assert m.side != r.side and m.name != r.name
        assert_same_rig(mirror_rig(m), r)


def test_save_and_load_round_trip(tmp_path, rigs):
    r = rigs["small_right"]
    glb, js = save_rig(r, tmp_path)
    assert glb.name == "small_right.glb" and js.name == "small_right.json"
    back = load_rig_files(js)
    assert_same_rig(back, r, weight_tol=1e-7)
    # a mirrored rig written and read again is the committed left rig
    save_rig(mirror_rig(r), tmp_path)
    assert_same_rig(load_rig_files(tmp_path / "small_left.json"), rigs["small_left"], weight_tol=1e-7)


def test_load_rig_mirrors_on_request():
    rig = load_rig("adult_right", side="left")
    assert rig.side == "left" and rig.name == "adult_left"


def test_bind_pose_skinning_reproduces_the_mesh(rigs):
    r = rigs["adult_right"]
    np.testing.assert_allclose(lbs(r, r.rest_world()), r.vertices, atol=1e-9)


def test_handrig_skin_api(rigs):
    r = rigs["small_right"]
    np.testing.assert_allclose(r.skin(r.rest_world()), r.vertices, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# user rigs
# ---------------------------------------------------------------------------------------------
def _top4(dense):
    order = np.argsort(-dense, axis=1, kind="stable")[:, :4]
    w = np.take_along_axis(dense, order, axis=1)
    w = w / w.sum(axis=1, keepdims=True)
    return np.where(w > 0, order, 0), w


def write_user_glb(rig, path, names, *, ends=None, root=None, twist=None, forearm=None, skin=True):
    """Write ``rig`` as someone else's skinned hand: joint nodes named by ``names`` (joint -> node
    name; joints left out are dropped and their weight goes to the nearest kept ancestor),
    optional end nodes at the fingertips (``ends``: finger -> name), an armature root node
    (``root``: (translation, rotation, uniform scale)), an unmapped ``twist`` bone (name,
    parent joint) that takes half of its parent's weights, and a ``forearm`` bone (name, z) above
    the wrist that takes all weight of the skin beyond ``z`` and 30 % in the 1 cm before it."""
    world = rig.rest_world()
    t0, q0, s0 = root if root else (np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), 1.0)
    bind = so3.compose(t0, q0)
    keep = [JOINTS[j] for j in TOPO_ORDER if JOINTS[j] in names]
    nodes, index = [], {}
    doc = new_document("test")

    def kept_ancestor(j):
        while j not in names:
            j = JOINTS[PARENTS[JOINT_INDEX[j]]]
        return j

    def add(name, local_t, local_q, parent):
        nodes.append({"name": name, "translation": [float(x) for x in local_t],
                      "rotation": [float(x) for x in so3.normalize(local_q)]})
        k = len(nodes) - 1
        if parent is not None:
            nodes[parent].setdefault("children", []).append(k)
        return k

    scene_world = {}
    root_node = None
    if root:
        nodes.append({"name": "Armature", "translation": [float(x) for x in t0],
                      "rotation": [float(x) for x in q0], "scale": [float(s0)] * 3})
        root_node = 0
    if forearm:
        fw = np.eye(4)
        fw[2, 3] = 0.25
        arm = add(forearm[0], fw[:3, 3] / s0, [0, 0, 0, 1], root_node)
        scene_world[arm] = fw
    for j in keep:
        wj = world[JOINT_INDEX[j]]
        if j == "wrist" and forearm:
            parent, pw = arm, fw
        elif j == "wrist":
            parent, pw = root_node, np.eye(4)
        else:
            pj = kept_ancestor(JOINTS[PARENTS[JOINT_INDEX[j]]])
            parent, pw = index[pj], world[JOINT_INDEX[pj]]
        local = np.linalg.inv(pw) @ wj
        index[j] = add(names[j], local[:3, 3] / s0, so3.from_matrix(local[:3, :3]), parent)
        scene_world[index[j]] = wj
    for f, end_name in (ends or {}).items():
        distal = finger_chain(f)[-2]
        wd = world[JOINT_INDEX[distal]]
        hit = geo.raycast(rig.vertices, faces_of(rig), wd[:3, 3], -wd[:3, 2])
        length = hit[2]
        k = add(end_name, np.array([0.0, 0.0, -length]) / s0, [0, 0, 0, 1], index[distal])
        e = wd.copy()
        e[:3, 3] = hit[0]
        scene_world[k] = e
    sj = np.asarray(rig.skin_joints).astype(np.int64)
    node_of = np.array([index[kept_ancestor(j)] for j in JOINTS])
    if twist:
        tname, tparent = twist
        k = add(tname, [0.0, 0.0, 0.0], [0, 0, 0, 1], index[tparent])
        scene_world[k] = world[JOINT_INDEX[tparent]]
    skin_nodes = sorted(scene_world)
    col = {n: i for i, n in enumerate(skin_nodes)}
    dense = np.zeros((len(rig.vertices), len(skin_nodes)))
    rows = np.repeat(np.arange(len(sj)), 4)
    np.add.at(dense, (rows, np.array([col[n] for n in node_of[sj.ravel()]])), rig.skin_weights.ravel())
    if twist:
        a, b = col[index[twist[1]]], col[len(nodes) - 1]
        dense[:, b] = 0.5 * dense[:, a]
        dense[:, a] *= 0.5
    if forearm:
        z = rig.vertices[:, 2]
        a = col[arm]
        part = (z > forearm[1] - 0.01) & (z <= forearm[1])
        dense[part] *= 0.7
        dense[part, a] = 0.3
        dense[z > forearm[1]] = 0.0
        dense[z > forearm[1], a] = 1.0
    jj, ww = _top4(dense)
    doc.json["nodes"] = nodes
    mesh_node = {"name": "hand_mesh", "mesh": 0}
    ibm = []
    for n in skin_nodes:
        w_scene = bind @ scene_world[n] @ np.diag([s0, s0, s0, 1.0])  # the node's scene transform
        w_scene[:3, 3] = bind[:3, :3] @ scene_world[n][:3, 3] + bind[:3, 3]
        ibm.append((np.linalg.inv(w_scene) @ bind).T.reshape(16))
    pos = doc.add_accessor(rig.vertices.astype(np.float32), FLOAT, "VEC3", target=34962, minmax=True)
    idx = doc.add_accessor(faces_of(rig).reshape(-1, 1).astype(np.uint32), UINT, "SCALAR", target=34963)
    prim = {"attributes": {"POSITION": pos}, "indices": idx}
    if skin:
        prim["attributes"]["JOINTS_0"] = doc.add_accessor(jj.astype(np.uint16), USHORT, "VEC4", target=34962)
        prim["attributes"]["WEIGHTS_0"] = doc.add_accessor(ww.astype(np.float32), FLOAT, "VEC4", target=34962)
        acc = doc.add_accessor(np.array(ibm, dtype=np.float32), FLOAT, "MAT4")
        doc.json["skins"] = [{"joints": skin_nodes, "inverseBindMatrices": acc}]
        mesh_node["skin"] = 0
    doc.json["meshes"] = [{"primitives": [prim]}]
    nodes.append(mesh_node)
    doc.json["scenes"] = [{"nodes": [0 if root else index["wrist"], len(nodes) - 1]}]
    doc.json["scene"] = 0
    write_glb(doc, path)
    return path


def mixamo_names(side="right", prefix="mixamorig:"):
    return {j: prefix + n.split(":", 1)[1] for j, n in _mixamo(side).items()}


MIXAMO_ENDS = {f: ("HandThumb4" if f == "thumb" else f"Hand{'Pinky' if f == 'little' else f.capitalize()}4")
               for f in FINGERS}


def test_normalize_name_tolerates_prefix_variants():
    assert normalize_name("mixamorig:RightHand") == normalize_name("mixamorig_RightHand") \
        == normalize_name("RightHand") == normalize_name("RightHand.001") == "righthand"


def test_mixamo_user_rig(tmp_path, rigs):
    ref = rigs["adult_right"]
    names = mixamo_names(prefix="mixamorig_")
    ends = {f: "mixamorig_Right" + MIXAMO_ENDS[f] for f in FINGERS}
    for f in FINGERS:
        names.pop(f"{f}_tip")
    q = so3.from_axis_angle([0.3, 1.0, -0.2], 1.1)  # the hand somewhere in a scene, in cm
    path = write_user_glb(ref, tmp_path / "mixamo_hand.glb", names, ends=ends,
                          root=(np.array([0.4, 1.2, -0.3]), q, 0.01),
                          twist=("mixamorig_RightHandIndex1_twist", "index_proximal"))
    rig = load_user_rig(path)  # map and side found by themselves
    assert rig.side == "right" and rig.meta["map"] == "mixamo"
    assert set(rig.meta["synthesised"]) >= {"palm", "index_metacarpal", "little_metacarpal"}
    # rig space recovered: the joints the file has are where the bundled rig has them
    pos, ref_pos = rig.rest_world()[:, :3, 3], ref.rest_world()[:, :3, 3]
    for j in names:
        np.testing.assert_allclose(pos[JOINT_INDEX[j]], ref_pos[JOINT_INDEX[j]], atol=1e-5, err_msg=j)
    np.testing.assert_allclose(rig.vertices, ref.vertices, atol=1e-5)
    # synthesised joints
    np.testing.assert_allclose(pos[JOINT_INDEX["palm"]], 0.5 * pos[JOINT_INDEX["middle_proximal"]], atol=1e-9)
    mc = pos[JOINT_INDEX["ring_metacarpal"]]
    assert 0 < -mc[2] < 0.3 * -pos[JOINT_INDEX["ring_proximal"], 2]
    tips = np.array([pos[JOINT_INDEX[f"{f}_tip"]] for f in FINGERS])
    assert np.all(geo.point_triangle_distance(tips, rig.vertices, faces_of(rig)) < 0.3e-3)
    np.testing.assert_allclose(tips, np.array([ref_pos[JOINT_INDEX[f"{f}_tip"]] for f in FINGERS]), atol=0.5e-3)
    # weights: the twist bone's share is back on index_proximal; at most 4 influences
    sj = np.asarray(rig.skin_joints).astype(np.int64)
    assert sj.shape[1] == 4
    np.testing.assert_allclose(rig.skin_weights.sum(axis=1), 1.0, atol=1e-6)
    w_ip = np.where(sj == JOINT_INDEX["index_proximal"], rig.skin_weights, 0).sum(axis=1)
    sj_ref = np.asarray(ref.skin_joints).astype(np.int64)
    w_ip_ref = np.where(sj_ref == JOINT_INDEX["index_proximal"], ref.skin_weights, 0).sum(axis=1)
    room = (ref.skin_weights > 0).sum(axis=1) <= 3  # the twist split kept all influences
    assert room.sum() > 1000 and (w_ip_ref[room] > 0.5).sum() > 100
    np.testing.assert_allclose(w_ip[room], w_ip_ref[room], atol=1e-5)
    # bind pose reproduces the mesh; a pose moves the skin as the bundled rig does
    np.testing.assert_allclose(lbs(rig, rig.rest_world()), rig.vertices, atol=1e-9)
    assert [(d.joint, d.kind) for d in rig.dofs] == dof_layout()
    a = some_angles(ref)
    diff = np.linalg.norm(lbs(rig, posed(rig, a)) - lbs(ref, posed(ref, a)), axis=1)
    assert diff.max() < 1e-3 and np.median(diff) < 1e-6  # (the twist split drops a few tiny weights)


def test_vrm_user_rig_left_hand_without_tips(tmp_path, rigs):
    ref = rigs["small_left"]
    names = _vrm1("left")
    path = write_user_glb(ref, tmp_path / "avatar.glb", names)
    rig = load_user_rig(path, joint_map="vrm1")
    assert rig.side == "left" and rig.name == "avatar_left"
    assert {f"{f}_tip" for f in FINGERS} <= set(rig.meta["synthesised"])
    world = rig.rest_world()
    tips = np.array([world[JOINT_INDEX[f"{f}_tip"], :3, 3] for f in FINGERS])
    assert np.all(geo.point_triangle_distance(tips, rig.vertices, faces_of(rig)) < 0.3e-3)
    for k, f in enumerate(FINGERS):
        distal = world[JOINT_INDEX[finger_chain(f)[-2]]]
        assert (distal[:3, :3].T @ (tips[k] - distal[:3, 3]))[1] < 0  # pad (palm) side
    np.testing.assert_allclose(lbs(rig, rig.rest_world()), ref.vertices, atol=1e-5)
    a = some_angles(ref)
    prox = [JOINT_INDEX[f"{f}_distal"] for f in FINGERS]
    np.testing.assert_allclose(posed(rig, a)[prox, :3, 3], posed(ref, a)[prox, :3, 3], atol=1e-5)
    # a left hand mirrored on request is a right hand
    assert load_rig(str(path), joint_map="vrm1", side="right").side == "right"


def test_user_rig_is_cut_at_the_wrist(tmp_path, rigs):
    ref = rigs["adult_right"]
    names = mixamo_names()
    path = write_user_glb(ref, tmp_path / "arm.glb", names, forearm=("mixamorig:RightForeArm", 0.02))
    rig = load_user_rig(path, joint_map="mixamo")
    z = ref.vertices[:, 2]
    assert len(rig.vertices) < len(ref.vertices)
    assert rig.vertices[:, 2].max() <= 0.02 + 3e-3  # only skin that follows the hand
    assert len(rig.vertices) >= np.sum(z <= 0.02)
    # the forearm's share of the kept skin went to the wrist
    sj = np.asarray(rig.skin_joints).astype(np.int64)
    band = (rig.vertices[:, 2] > 0.011) & (rig.vertices[:, 2] <= 0.019)
    w_wrist = np.where(sj == JOINT_INDEX["wrist"], rig.skin_weights, 0).sum(axis=1)
    assert band.any() and np.all(w_wrist[band] > 0.99)
    np.testing.assert_allclose(rig.skin_weights.sum(axis=1), 1.0, atol=1e-6)


def test_vrm_humanoid_extension_maps_arbitrary_node_names(tmp_path, rigs):
    ref = rigs["adult_right"]
    vrm = _vrm1("right")
    names = {j: f"J_{k:02d}" for k, j in enumerate(vrm)}
    path = write_user_glb(ref, tmp_path / "vrm.glb", names)
    doc = load_gltf(path)
    by_name = {n["name"]: i for i, n in enumerate(doc.json["nodes"])}
    doc.json["extensionsUsed"] = ["VRMC_vrm"]
    doc.json["extensions"] = {"VRMC_vrm": {"specVersion": "1.0", "humanoid": {"humanBones": {
        vrm[j]: {"node": by_name[names[j]]} for j in vrm}}}}
    write_glb(doc, path)
    rig = load_user_rig(path)
    assert rig.side == "right" and rig.meta["map"].startswith("vrm")
    np.testing.assert_allclose(rig.rest_world()[JOINT_INDEX["ring_distal"]],
                               ref.rest_world()[JOINT_INDEX["ring_distal"]], atol=1e-6)


def test_user_rig_errors(tmp_path, rigs):
    ref = rigs["adult_right"]
    with pytest.raises(RigError, match="no skin"):
        load_user_rig(write_user_glb(ref, tmp_path / "noskin.glb", mixamo_names(), skin=False))
    names = {j: f"bone{k}" for k, j in enumerate(JOINTS)}
    with pytest.raises(RigError, match="no node names match"):
        load_user_rig(write_user_glb(ref, tmp_path / "odd.glb", names))
    few = mixamo_names()
    del few["ring_intermediate"], few["thumb_distal"]
    with pytest.raises(RigError, match="missing: thumb_distal, ring_intermediate") as e:
        load_user_rig(write_user_glb(ref, tmp_path / "few.glb", few))
    assert "few.glb" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(RigError, match="unknown joint map"):
        load_user_rig(RIGS / "adult_right.glb", joint_map="nosuchmap")
    with pytest.raises(RigError, match="no such file"):
        load_user_rig(tmp_path / "missing.glb")
    custom = tmp_path / "map.json"
    custom.write_text(json.dumps({"sides": {"right": {"wrist": "bone1", "elbow": "x"}}}))
    with pytest.raises(RigError, match="not an OpenXR joint"):
        load_user_rig(tmp_path / "odd.glb", joint_map=str(custom))


def test_user_rig_with_a_custom_map_file(tmp_path, rigs):
    ref = rigs["adult_right"]
    names = {j: f"bone{k}" for k, j in enumerate(JOINTS) if not j.endswith("_tip") and j != "palm"}
    path = write_user_glb(ref, tmp_path / "custom.glb", names)
    custom = tmp_path / "map.json"
    custom.write_text(json.dumps({"name": "mine", "sides": {"right": names}}))
    rig = load_user_rig(path, joint_map=str(custom))
    assert rig.meta["map"] == "mine" and rig.side == "right"  # side from the geometry
    assert rig.meta["side_from"] == "geometry"
    np.testing.assert_allclose(rig.rest_world()[:, :3, 3][JOINT_INDEX["index_metacarpal"]],
                               ref.rest_world()[JOINT_INDEX["index_metacarpal"], :3, 3], atol=1e-6)


def test_bundled_glb_loads_as_a_user_rig(rigs):
    ref = rigs["small_right"]
    rig = load_user_rig(RIGS / "small_right.glb")
    assert rig.meta["map"] == "openxr" and rig.meta["synthesised"] == []
    np.testing.assert_allclose(rig.rest_world(), ref.rest_world(), atol=1e-9)
    for a, b in zip(rig.dofs, ref.dofs):
        assert (a.joint, a.kind) == (b.joint, b.kind)
        np.testing.assert_allclose(a.axis, b.axis, atol=1e-9)
