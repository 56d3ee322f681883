"""USD plugin: reading object animations, writing the UsdSkel hand, validation, skinning, bad input.

The object assets are built in code (an Xform with time-sampled ops and a hoconv customData tag,
plus a Y-up metre and a Z-up centimetre variant) next to the same animation as a .glb.
"""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, UsdValidation, Vt

from hoconv import api, so3
from hoconv.errors import InputError
from hoconv.hand import JOINTS, TOPO_ORDER, HandMotion
from hoconv.rom import rom_motion
from hoconv_plugins.gltf.document import new_document, write_glb
from hoconv_plugins.usd.asset import UsdAsset, stage_to_hoconv

FLOAT = 5126
KEY_T = np.array([0.0, 0.5, 1.0, 1.5])
#: object (phone) translation (m, Y-up) and yaw (degrees about +Y) at KEY_T; lid hinge angle about +X
PHONE_T = np.array([[0.0, 0.8, 0.0], [0.1, 0.85, -0.05], [0.2, 0.9, 0.0], [0.25, 0.9, 0.05]])
PHONE_YAW = np.array([0.0, 30.0, 75.0, 100.0])
LID_T = np.array([0.0, 0.005, -0.04])
LID_ANGLE = np.array([0.0, 40.0, 120.0, 160.0])
WORLD_T = np.array([0.3, 0.0, -0.2])  # static offset of the default prim (m, Y-up)
TIMES = np.linspace(0.0, 1.6, 33)  # includes in-between and past-the-end times


@pytest.fixture(scope="module")
def rig():
    return api.load_rig("adult_right")


@pytest.fixture(scope="module")
def validator():
    ctx = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())

    def errors(stage_or_path):
        stage = Usd.Stage.Open(str(stage_or_path)) if isinstance(stage_or_path, (str, Path)) else stage_or_path
        return [f"{e.GetName()}: {e.GetMessage()}" for e in ctx.Validate(stage)
                if e.GetType() == UsdValidation.ValidationErrorType.Error]
    return errors


# --------------------------------------------------------------------------------------------------
# builders
# --------------------------------------------------------------------------------------------------
def object_stage(path: Path, *, cm: bool = False, z_up: bool = False, world_animated: bool = False) -> Path:
    """/World (defaultPrim, static offset) / phone (tagged; translate + rotate about up, time
    sampled) / lid (static translate + hinge rotateX, time sampled), in metres Y-up or in the
    equivalent centimetre / Z-up authoring."""
    stage = Usd.Stage.CreateNew(str(path))
    mpu = 0.01 if cm else 1.0
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if z_up else UsdGeom.Tokens.y)
    stage.SetTimeCodesPerSecond(24.0)
    stage.SetStartTimeCode(0.0)
    stage.SetEndTimeCode(36.0)
    ci = np.linalg.inv(stage_to_hoconv(mpu, "Z" if z_up else "Y"))

    def vec(v):  # hoconv vector (m, Y-up) -> stage vector
        return Gf.Vec3d(*(ci[:3, :3] @ v).tolist())

    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    op = world.AddTranslateOp()
    if world_animated:
        op.Set(vec(WORLD_T), 0.0)
        op.Set(vec(WORLD_T * 2), 36.0)
    else:
        op.Set(vec(WORLD_T))
    phone = UsdGeom.Xform.Define(stage, "/World/phone")
    phone.GetPrim().SetCustomDataByKey("hoconv", {"object": "phone", "note": "keep me"})
    tr = phone.AddTranslateOp()
    yaw = phone.AddRotateZOp() if z_up else phone.AddRotateYOp()
    lid = UsdGeom.Xform.Define(stage, "/World/phone/lid")
    lid.AddTranslateOp().Set(vec(LID_T))
    hinge = lid.AddRotateXOp()
    for k, t in enumerate(KEY_T):
        code = t * 24.0
        tr.Set(vec(PHONE_T[k]), code)
        yaw.Set(float(PHONE_YAW[k]), code)
        hinge.Set(float(LID_ANGLE[k]), code)
    cube = UsdGeom.Cube.Define(stage, "/World/phone/body")
    cube.CreateSizeAttr(0.1 / mpu)
    cube.CreateExtentAttr([(-0.05 / mpu,) * 3, (0.05 / mpu,) * 3])
    stage.GetRootLayer().Save()
    return path


def object_glb(path: Path) -> Path:
    """The same animation as a glTF: World (static) > phone (T + R about Y) > lid (T + R about X)."""
    doc = new_document("hoconv-tests")
    doc.json["nodes"] = [
        {"name": "World", "translation": WORLD_T.tolist(), "children": [1]},
        {"name": "phone", "children": [2], "extras": {"hoconv": {"object": "phone"}}},
        {"name": "lid", "translation": LID_T.tolist()},
    ]
    doc.json["scenes"] = [{"nodes": [0]}]
    doc.json["scene"] = 0
    tin = doc.add_accessor(KEY_T.astype(np.float32)[:, None], FLOAT, "SCALAR", minmax=True)
    tr = doc.add_accessor(PHONE_T.astype(np.float32), FLOAT, "VEC3")
    yq = so3.from_axis_angle([0, 1, 0], np.radians(PHONE_YAW)).astype(np.float32)
    hq = so3.from_axis_angle([1, 0, 0], np.radians(LID_ANGLE)).astype(np.float32)
    rq = doc.add_accessor(yq, FLOAT, "VEC4")
    hq = doc.add_accessor(hq, FLOAT, "VEC4")
    doc.json["animations"] = [{"name": "open", "samplers": [
        {"input": tin, "output": tr}, {"input": tin, "output": rq}, {"input": tin, "output": hq}],
        "channels": [{"sampler": 0, "target": {"node": 1, "path": "translation"}},
                     {"sampler": 1, "target": {"node": 1, "path": "rotation"}},
                     {"sampler": 2, "target": {"node": 2, "path": "rotation"}}]}]
    write_glb(doc, path)
    return path


def usdskel_queries(stage: Usd.Stage):
    """(skeleton query, skinning query of the one skinned mesh, C: stage -> hoconv coordinates) of
    the stage's one SkelRoot, through ``UsdSkel.Cache``."""
    c = stage_to_hoconv(UsdGeom.GetStageMetersPerUnit(stage), UsdGeom.GetStageUpAxis(stage))
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(next(p for p in stage.Traverse() if p.IsA(UsdSkel.Root)))
    cache.Populate(root, Usd.PrimDefaultPredicate)
    (binding,) = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
    (skin_q,) = binding.GetSkinningTargets()
    return cache.GetSkelQuery(binding.GetSkeleton()), skin_q, c


def skinning_errors(stage: Usd.Stage, rig, motion, every: int = 1) -> tuple[float, float]:
    """(joint, vertex) largest errors in metres of UsdSkel's evaluation of ``stage`` (joint world
    transforms, LBS skinned points) against ``rig.world`` / ``rig.skin`` of ``motion``."""
    skel_q, skin_q, c = usdskel_queries(stage)
    ci = np.linalg.inv(c)
    rest_points = UsdGeom.Mesh(skin_q.GetPrim()).GetPointsAttr().Get()
    ref = rig.world(motion.wrist, motion.rotations)
    tcps = stage.GetTimeCodesPerSecond()
    xf = UsdGeom.XformCache()
    worst_j = worst_v = 0.0
    for k in range(0, len(motion.times), every):
        code = Usd.TimeCode(float(motion.times[k]) * tcps)
        xf.SetTime(code)
        jw = np.array([c @ np.array(m).T @ ci for m in skel_q.ComputeJointWorldTransforms(xf)])
        worst_j = max(worst_j, float(np.abs(jw[:, :3, 3] - ref[k][list(TOPO_ORDER)][:, :3, 3]).max()))
        pts = Vt.Vec3fArray(rest_points)
        assert skin_q.ComputeSkinnedPoints(skel_q.ComputeSkinningTransforms(code), pts, code)
        sw = c @ np.array(xf.GetLocalToWorldTransform(skel_q.GetPrim())).T  # skel space -> hoconv
        v = np.array(pts, dtype=np.float64) @ sw[:3, :3].T + sw[:3, 3]
        worst_v = max(worst_v, float(np.abs(v - rig.skin(ref[k])).max()))
    return worst_j, worst_v


def hand_on(asset, rig, node="phone", times=None) -> HandMotion:
    """A short hand motion whose wrist follows ``node`` (offset 5 cm) and whose fingers curl."""
    times = KEY_T if times is None else times
    obj = asset.sample_world([node], times)[0]
    off = so3.compose([0.0, 0.05, 0.0], so3.from_axis_angle([0, 0, 1], 0.3))
    angles = np.linspace(0, 1, len(times))[:, None] * np.array([d.upper for d in rig.dofs])[None] * 0.5
    return HandMotion(times, obj @ off, rig.local_rotations(angles))


# --------------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", [dict(), dict(cm=True), dict(z_up=True), dict(cm=True, z_up=True)],
                         ids=["m_yup", "cm_yup", "m_zup", "cm_zup"])
def test_sample_world_matches_gltf(tmp_path, variant):
    glb = api.read(object_glb(tmp_path / "phone.glb"))
    usd = api.read(object_stage(tmp_path / "phone.usda", **variant))
    assert usd.tagged_objects() == [("phone", {"object": "phone", "note": "keep me"})]
    assert usd.animation_names() == ["default"]
    assert usd.time_range() == pytest.approx((0.0, 1.5))
    a = glb.sample_world(["phone", "lid"], TIMES)
    b = usd.sample_world(["phone", "/World/phone/lid"], TIMES)
    assert a.shape == b.shape == (2, len(TIMES), 4, 4)
    assert np.abs(a - b).max() < 1e-6


def test_any_op_order_and_paths(tmp_path):
    path = tmp_path / "ops.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    x = UsdGeom.Xform.Define(stage, "/a")
    stage.SetDefaultPrim(x.GetPrim())
    s = x.AddScaleOp()
    o = x.AddOrientOp()
    t = x.AddTranslateOp(opSuffix="pivot")
    r = x.AddRotateXYZOp()
    for code, (sv, ov, tv, rv) in {0.0: (1.0, 0.0, 0.1, 10.0), 24.0: (2.0, 50.0, 0.3, -20.0)}.items():
        s.Set(Gf.Vec3f(sv, 1.0, 1.0), code)
        q = so3.from_axis_angle([0, 0, 1], np.radians(ov))
        o.Set(Gf.Quatf(float(q[3]), *map(float, q[:3])), code)
        t.Set(Gf.Vec3d(tv, 0.0, 0.0), code)
        r.Set(Gf.Vec3f(rv, 5.0, 0.0), code)
    UsdGeom.Xform.Define(stage, "/b").AddTransformOp()  # a second root, static matrix
    UsdGeom.Xform.Define(stage, "/a/b")
    stage.GetRootLayer().Save()
    asset = api.read(path)
    m = asset.sample_world(["/a"], [0.5, 1.0])[0]
    # xformOpOrder lists the outermost op first: M = S @ O @ T @ R (column vectors); rotateXYZ
    # applies X, then Y, then Z. Halfway, every op value is interpolated on its own.
    for k, (sv, ov, tv, rv) in enumerate([(1.5, 25.0, 0.2, -5.0), (2.0, 50.0, 0.3, -20.0)]):
        rot = so3.multiply(so3.from_axis_angle([0, 1, 0], np.radians(5.0)), so3.from_axis_angle([1, 0, 0], np.radians(rv)))
        expect = (np.diag([sv, 1.0, 1.0, 1.0]) @ so3.compose([0, 0, 0], so3.from_axis_angle([0, 0, 1], np.radians(ov)))
                  @ so3.compose([tv, 0, 0], [0, 0, 0, 1]) @ so3.compose([0, 0, 0], rot))
        assert np.allclose(m[k], expect, atol=1e-6)
    with pytest.raises(InputError, match="2 prims are named 'b'"):
        asset.sample_world(["b"], [0.0])
    assert asset.sample_world(["/a/b", "/b"], [0.0]).shape == (2, 1, 4, 4)
    with pytest.raises(InputError, match="no prim named"):
        asset.sample_world(["nope"], [0.0])


def test_inspect_summary(tmp_path, cli):
    path = object_stage(tmp_path / "phone.usda", cm=True, z_up=True)
    s = api.inspect(path)
    assert s["format"] == "usd" and s["stage"]["upAxis"] == "Z" and s["stage"]["metersPerUnit"] == 0.01
    assert [n["name"] for n in s["nodes"]] == ["World", "phone", "lid", "body"]
    assert s["animations"][0]["duration"] == pytest.approx(1.5)
    assert s["objects"] == [{"node": "phone", "object": "phone", "note": "keep me"}]
    rc, out, err = cli("inspect", path)
    assert rc == 0 and "phone" in out and err == ""
    rc, out, err = cli("inspect", "--json", path)
    assert rc == 0 and '"upAxis": "Z"' in out


# --------------------------------------------------------------------------------------------------
# writing the hand
# --------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def rom_files(tmp_path_factory):
    from hoconv.cli import main

    d = tmp_path_factory.mktemp("rom")
    out = {}
    for ext in (".usda", ".usdc", ".usdz", ".glb"):
        out[ext] = d / f"rom{ext}"
        assert main(["-q", "rig", "rom", "adult_right", str(out[ext])]) == 0
    return out


def test_rom_new_stage_metadata(rom_files):
    stage = Usd.Stage.Open(str(rom_files[".usda"]))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0 and UsdGeom.GetStageUpAxis(stage) == "Y"
    assert stage.GetTimeCodesPerSecond() == 30.0 and stage.GetDefaultPrim().GetName() == "World"
    root = stage.GetPrimAtPath("/World/hoconv_right_hand")
    assert root.IsA(UsdSkel.Root)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/World/hoconv_right_hand/right_hand_skeleton"))
    joints = list(skel.GetJointsAttr().Get())
    assert joints[0] == "right_wrist" and "right_wrist/right_index_metacarpal/right_index_proximal" in joints
    assert sorted(j.rsplit("/", 1)[-1] for j in joints) == sorted(f"right_{j}" for j in JOINTS)
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/World/hoconv_right_hand/right_hand_skeleton/right_hand_animation"))
    motion, _ = rom_motion(api.load_rig("adult_right"))
    for attr in (anim.GetTranslationsAttr(), anim.GetRotationsAttr(), anim.GetScalesAttr()):
        assert attr.GetTimeSamples() == pytest.approx(list(motion.times * 30.0))
    assert stage.GetEndTimeCode() == pytest.approx(motion.times[-1] * 30.0)
    mesh = stage.GetPrimAtPath("/World/hoconv_right_hand/right_hand_mesh")
    b = UsdSkel.BindingAPI(mesh)
    assert b.GetJointIndicesPrimvar().GetElementSize() == 4 and b.GetJointWeightsPrimvar().GetElementSize() == 4
    assert b.GetJointIndicesPrimvar().GetInterpolation() == "vertex"
    rec = api.read(rom_files[".usda"]).summary()["hoconv"]
    assert [h["rig"] for h in rec["hands"]] == ["adult_right"] and rec["rom"]["frames"] == len(motion.times)
    assert isinstance(rec["rom"]["segments"], list)


@pytest.mark.parametrize("ext", [".usda", ".usdc", ".usdz"])
def test_rom_validates_and_skins(rom_files, rig, validator, ext):
    assert validator(rom_files[ext]) == []
    stage = Usd.Stage.Open(str(rom_files[ext]))
    motion, _ = rom_motion(rig)
    joint_err, skin_err = skinning_errors(stage, rig, motion, every=5)
    assert joint_err < 1e-4 and skin_err < 1e-4


def test_rom_usd_matches_gltf(rom_files, rig):
    motion, _ = rom_motion(rig)
    names = rig.node_names
    a = api.read(rom_files[".glb"]).sample_world(names, motion.times)
    b = api.read(rom_files[".usda"]).sample_world(names, motion.times)
    assert np.abs(a[..., :3, 3] - b[..., :3, 3]).max() < 1e-4
    ref = rig.world(motion.wrist, motion.rotations)
    assert np.abs(np.moveaxis(b, 0, 1)[..., :3, 3] - ref[..., :3, 3]).max() < 1e-4


@pytest.mark.parametrize("variant", [dict(), dict(cm=True, z_up=True), dict(cm=True, z_up=True, world_animated=True)],
                         ids=["m_yup", "cm_zup", "cm_zup_animated_parent"])
def test_with_hand_on_object_stage(tmp_path, rig, validator, variant):
    src = object_stage(tmp_path / "phone.usda", **variant)
    before = Sdf.Layer.FindOrOpen(str(src)).ExportToString()
    asset = api.read(src)
    motion = hand_on(asset, rig)
    out = api.write(asset.with_hand(rig, motion, extras={"package": "phone"}), tmp_path / "out.usda")
    assert Sdf.Layer.FindOrOpen(str(src)).ExportToString() == before  # the source is untouched
    assert validator(out) == []
    back = api.read(out)
    # everything of the input is kept
    for p in ("/World/phone", "/World/phone/lid", "/World/phone/body"):
        assert back.stage.GetPrimAtPath(p)
    assert back.tagged_objects() == asset.tagged_objects()
    assert np.abs(back.sample_world(["phone", "lid"], TIMES) - asset.sample_world(["phone", "lid"], TIMES)).max() < 1e-9
    # the hand lands on the object, in metres/+Y-up once read back
    got = back.sample_world(rig.node_names, motion.times)
    ref = rig.world(motion.wrist, motion.rotations)
    assert np.abs(np.moveaxis(got, 0, 1)[..., :3, 3] - ref[..., :3, 3]).max() < 1e-4
    joint_err, skin_err = skinning_errors(back.stage, rig, motion)
    assert joint_err < 1e-4 and skin_err < 1e-4
    assert back.summary()["hoconv"]["package"] == "phone"
    with pytest.raises(InputError, match="already has a right hand"):
        back.with_hand(rig, motion)


def test_write_is_deterministic(tmp_path, rig):
    src = api.read(object_stage(tmp_path / "phone.usda"))
    hand = src.with_hand(rig, hand_on(src, rig))
    for ext in (".usda", ".usdc", ".usdz"):
        a = api.write(hand, tmp_path / f"a{ext}").read_bytes()
        b = api.write(hand, tmp_path / f"b{ext}").read_bytes()
        assert a == b, ext


# --------------------------------------------------------------------------------------------------
# copy
# --------------------------------------------------------------------------------------------------
def _layer_text(path: Path) -> str:
    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    return layer.ExportToString()


@pytest.mark.parametrize("chain", [(".usda", ".usdc", ".usda"), (".usda", ".usd"), (".usda", ".usdz"),
                                   (".usda", ".usdz", ".usdc")])
def test_copy_lossless(tmp_path, cli, chain):
    files = [object_stage(tmp_path / f"f0{chain[0]}", cm=True, z_up=True)]
    for k, ext in enumerate(chain[1:], 1):
        files.append(tmp_path / f"f{k}{ext}")
        rc, out, err = cli("copy", files[-2], files[-1])
        assert rc == 0, err
    ref = _layer_text(files[0])
    for f in files[1:]:
        stage = Usd.Stage.Open(str(f))  # keep the stage alive while its root layer is used
        assert stage.GetRootLayer().ExportToString() == ref, f
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


def test_copy_rebases_relative_references(tmp_path, cli):
    (tmp_path / "src").mkdir()
    (tmp_path / "dst").mkdir()
    object_stage(tmp_path / "src" / "part.usda")
    shot = tmp_path / "src" / "shot.usda"
    stage = Usd.Stage.CreateNew(str(shot))
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    prim = stage.DefinePrim("/Shot", "Xform")
    stage.SetDefaultPrim(prim)
    prim.GetReferences().AddReference("./part.usda")
    stage.GetRootLayer().Save()
    rc, out, err = cli("copy", shot, tmp_path / "dst" / "shot.usdc")
    assert rc == 0, err
    back = api.read(tmp_path / "dst" / "shot.usdc")
    assert back.tagged_objects() == [("phone", {"object": "phone", "note": "keep me"})]
    assert back.stage.GetPrimAtPath("/Shot/phone/lid")


def test_new_asset_and_plugin_listed(cli):
    asset = api.new_asset("usd")
    assert isinstance(asset, UsdAsset) and asset.animation_names() == []
    rc, out, err = cli("plugins")
    assert rc == 0 and "usd" in out and "hoconv_read_asset" in out


# --------------------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------------------
def _bad_files(d: Path) -> dict[str, Path]:
    good = object_stage(d / "good.usdc")
    data = good.read_bytes()
    files = {
        "garbage.usda": b"#usda 1.0\ndef Xform \"A\" {\n  double3 xformOp:translate = (1, 2\n",
        "binary.usda": b"\x00\x01garbage\xff" * 10,
        "truncated.usdc": data[: len(data) // 2],
        "empty.usd": b"",
        "notazip.usdz": b"PK\x03\x04 not really a zip",
        "missing_sublayer.usda": b"#usda 1.0\n(\n    subLayers = [@./nothere.usda@]\n)\ndef Xform \"A\" {}\n",
        "missing_reference.usda": b"#usda 1.0\ndef Xform \"A\" (\n    prepend references = @./gone.usda@\n)\n{}\n",
    }
    out = {}
    for name, content in files.items():
        (d / name).write_bytes(content)
        out[name] = d / name
    return out


def test_bad_input_api(tmp_path):
    for name, path in _bad_files(tmp_path).items():
        with pytest.raises(InputError) as e:
            api.read(path)
        msg = str(e.value)
        assert "\n" not in msg and name in msg, msg
        assert "pxrInternal" not in msg and "Error in" not in msg, msg


def test_bad_input_cli(tmp_path, capfd):
    from hoconv.cli import main

    for name, path in _bad_files(tmp_path).items():
        out = tmp_path / f"out_{path.stem}.usda"
        capfd.readouterr()
        assert main(["copy", str(path), str(out)]) == 2
        assert main(["inspect", str(path)]) == 2
        o, e = capfd.readouterr()  # file-descriptor level: USD's own stderr output included
        lines = e.strip().splitlines()
        assert len(lines) == 2 and all(ln.startswith("hoconv: ") and name in ln for ln in lines), e
        assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith((".", "out_"))) == []


def test_bad_input_subprocess(tmp_path, hoconv_exe):
    path = _bad_files(tmp_path)["truncated.usdc"]
    r = subprocess.run([hoconv_exe, "copy", str(path), str(tmp_path / "o.usda")], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "truncated.usdc" in r.stderr, r.stderr
    assert not (tmp_path / "o.usda").exists()


def test_structure_helpers(tmp_path, rig):
    """node_index / node_parents / subtree / rest_local / mesh_triangles (what synthesis needs
    besides sample_world), Z-up centimetres read as metres +Y up."""
    path = object_stage(tmp_path / "phone.usda", cm=True, z_up=True)
    stage = Usd.Stage.Open(str(path))
    mesh = UsdGeom.Mesh.Define(stage, "/World/phone/lid/screen")
    mesh.CreatePointsAttr([(0, 0, 0), (10, 0, 0), (10, 0, 5), (0, 0, 5)])  # cm, Z up
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    stage.GetRootLayer().Save()
    asset = api.read(path)
    names = asset.node_names()
    assert names == ["World", "phone", "lid", "screen", "body"]
    assert list(asset.node_parents()) == [-1, 0, 1, 2, 1]
    assert [names[i] for i in asset.subtree("phone")] == ["phone", "lid", "screen", "body"]
    rest = asset.rest_local("lid")
    assert np.allclose(rest, so3.compose(LID_T, [0, 0, 0, 1]), atol=1e-9)  # hinge at its first key (0 deg)
    v, f = asset.mesh_triangles("screen")
    assert np.allclose(v, [[0, 0, 0], [0.1, 0, 0], [0.1, 0.05, 0], [0, 0.05, 0]]) and f.tolist() == [[0, 1, 2], [0, 2, 3]]
    assert asset.mesh_triangles("lid") is None
    hand = api.read(api.write(asset.with_hand(rig, hand_on(asset, rig)), tmp_path / "h.usda"))
    par = hand.node_parents()
    nn = hand.node_names()
    assert nn[par[hand.node_index("right_index_tip")]] == "right_index_distal"
    assert nn[par[hand.node_index("right_wrist")]] == "right_hand_skeleton"
    assert np.allclose(hand.rest_local("right_index_tip"), rig.rest_local()[JOINTS.index("index_tip")], atol=1e-6)


def test_preview_usd(tmp_path, rig, cli):
    src = api.read(object_stage(tmp_path / "phone.usda", cm=True, z_up=True))
    out = api.write(src.with_hand(rig, hand_on(src, rig)), tmp_path / "h.usdc")
    rc, o, e = cli("preview", out, "-o", tmp_path / "s.png", "--frames", "2", "--size", "64x48")
    assert rc == 0, e
    from PIL import Image
    with Image.open(tmp_path / "s.png") as im:
        assert im.width >= 128


def test_copy_usdz_with_packaged_sublayer(tmp_path, cli):
    from pxr import UsdUtils

    part = object_stage(tmp_path / "part.usda")
    top = tmp_path / "top.usda"
    top.write_text('#usda 1.0\n(\n    defaultPrim = "World"\n    metersPerUnit = 1\n    upAxis = "Y"\n'
                   '    subLayers = [@./part.usda@]\n)\n')
    pkg = tmp_path / "pkg.usdz"
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(top)), str(pkg))
    part.unlink()  # only the package holds it now
    assert api.read(pkg).tagged_objects()[0][0] == "phone"
    rc, out, err = cli("copy", pkg, tmp_path / "copy.usdz")
    assert rc == 0, err
    assert (tmp_path / "copy.usdz").read_bytes() == pkg.read_bytes()
    assert api.read(tmp_path / "copy.usdz").tagged_objects()[0][0] == "phone"


EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.glb"))


@pytest.mark.parametrize("example", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_examples_as_usd_read_like_gltf(tmp_path, example, validator):
    """The bundled example animations authored as USD (Y-up metres and Z-up centimetres) read
    back with the same world transforms, tags and time range as the .glb."""
    from hoconv_plugins.usd.from_gltf import write_from_gltf

    glb = api.read(example)
    names = glb.node_names()
    t0, t1 = glb.time_range()
    times = np.linspace(t0 - 0.1, t1 + 0.1, 97)
    ref = glb.sample_world(names, times)
    for kw, ext in ((dict(), ".usda"), (dict(meters_per_unit=0.01, up_axis="Z", time_codes_per_second=30.0), ".usdc")):
        usd = api.read(write_from_gltf(example, tmp_path / f"{example.stem}{ext}", **kw))
        assert validator(usd.stage) == []
        assert usd.tagged_objects() == glb.tagged_objects()
        assert usd.time_range() == pytest.approx(glb.time_range(), abs=1e-9)
        interps = {s.get("interpolation", "LINEAR") for a in glb.doc.json.get("animations", []) for s in a["samplers"]}
        if interps == {"LINEAR"}:
            got, want = usd.sample_world(names, times), ref
        else:  # STEP / CUBICSPLINE channels are resampled: exact at the samples USD holds
            codes = sorted({c for p in usd.stage.Traverse() for a in p.GetAttributes() for c in a.GetTimeSamples()})
            ts = np.array(codes) / usd.time_codes_per_second
            got, want = usd.sample_world(names, ts), glb.sample_world(names, ts)
        assert np.abs(got - want).max() < 1e-6


def test_record_values_round_trip(tmp_path, rig):
    """Every kind of value a synthesis record holds survives the layer file (USD writes an untyped
    Python list but cannot read it back: hoconv stores typed arrays or JSON strings)."""
    src = api.read(object_stage(tmp_path / "phone.usda"))
    extras = {"version": "0.1.0", "passes": ["keyposes", "retarget"], "ints": [1, 2, 3], "floats": [0.5, 2],
              "metrics": {"contact_mm": 0.14, "per_finger": {"thumb": 1.0}}, "warnings": [],
              "segments": [{"what": "x", "start": 0.0}], "flag": True, "none": None, "mixed": [1, "a"]}
    for ext in (".usda", ".usdc", ".usdz"):
        out = api.write(src.with_hand(rig, hand_on(src, rig), extras=extras), tmp_path / f"r{ext}")
        rec = api.read(out).summary()["hoconv"]
        for k, v in extras.items():
            if v is None:
                assert k not in rec
            else:
                assert rec[k] == v, (ext, k, rec[k])


def test_still_stage_has_no_animation(tmp_path):
    path = tmp_path / "still.usda"
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(240)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    stage.GetRootLayer().Save()
    asset = api.read(path)
    assert asset.animation_names() == [] and asset.time_range() == pytest.approx((1 / 24, 10.0))
