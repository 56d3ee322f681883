"""``hoconv in.usd* out.usd*`` (issue 6): the USD path does what the glTF path does.

Each bundled example animation is authored as a USD stage (Y-up metres ``.usda``; Z-up
centimetres at 30 time codes/s ``.usdc`` for two of them), converted with the CLI and compared with
the glTF conversion of the same ``.glb``: UsdSkel's own evaluation of the written stage (joint world
transforms through ``UsdSkel.Cache``) must reproduce the glTF path's joint positions within 0.1 mm,
the stage must validate with every registered validator, and everything the input held is kept.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Tf, Usd, UsdGeom, UsdSkel, UsdValidation, Vt

from hoconv import api
from hoconv.hand import JOINTS
from hoconv.rig import load_rig
from hoconv_plugins.usd.from_gltf import write_from_gltf
from test_usd import usdskel_queries

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
CASES = [("phone_dial", "m_yup"), ("camera_zoom", "m_yup"),
         ("cup_pour", "m_yup"), ("pestle_crush", "m_yup"), ("phone_dial", "cm_zup"),
         ("cup_pour", "cm_zup")]
VARIANTS = {"m_yup": (".usda", {}), "cm_zup": (".usdc", dict(meters_per_unit=0.01, up_axis="Z",
                                                             time_codes_per_second=30.0))}


@pytest.fixture(scope="module")
def gltf_outputs(tmp_path_factory):
    """{example: (output path, hand joint names, sample times, (26, T, 3) joint positions)} of the
    glTF path, converted once per module."""
    d = tmp_path_factory.mktemp("gltf")
    cache = {}

    def get(example):
        if example not in cache:
            out = d / f"{example}.glb"
            api.convert(EXAMPLES / f"{example}.glb", out)
            a = api.read(out)
            hand = a.summary()["hoconv"]["hands"][0]
            joints = [f"{hand['side']}_{j}" for j in JOINTS]
            t0, t1 = a.time_range(hand["animation"])
            times = np.round(np.linspace(t0, t1, int(round((t1 - t0) * 30)) + 1), 9)
            cache[example] = (out, joints, times, a.sample_world(joints, times, hand["animation"])[..., :3, 3])
        return cache[example]
    return get


@pytest.fixture(scope="module")
def validator():
    ctx = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())

    def errors(path):
        return [f"{e.GetName()}: {e.GetMessage()}" for e in ctx.Validate(Usd.Stage.Open(str(path)))
                if e.GetType() == UsdValidation.ValidationErrorType.Error]
    return errors


def usdskel_joint_positions(stage: Usd.Stage, times):
    """((J, T, 3) joint world positions in metres +Y up, joint names, (skeleton query, skinning
    query, C)) as UsdSkel evaluates them."""
    skel_q, skin_q, c = usdskel_queries(stage)
    ci = np.linalg.inv(c)
    names = [str(j).rsplit("/", 1)[-1] for j in skel_q.GetJointOrder()]
    xf = UsdGeom.XformCache()
    out = np.empty((len(names), len(times), 3))
    tcps = stage.GetTimeCodesPerSecond()
    for k, t in enumerate(times):
        xf.SetTime(Usd.TimeCode(float(t) * tcps))
        jw = np.array([c @ np.array(m).T @ ci for m in skel_q.ComputeJointWorldTransforms(xf)])
        out[:, k] = jw[:, :3, 3]
    return out, names, (skel_q, skin_q, c)


@pytest.mark.parametrize("example,variant", CASES,
                         ids=[f"{c.values[0]}-{c.values[1]}" if hasattr(c, "values") else f"{c[0]}-{c[1]}" for c in CASES])
def test_usd_conversion_matches_gltf(tmp_path, cli, gltf_outputs, validator, example, variant):
    ext, kw = VARIANTS[variant]
    src = write_from_gltf(EXAMPLES / f"{example}.glb", tmp_path / f"{example}{ext}", **kw)
    before = src.read_bytes()
    out = tmp_path / f"out{ext}"
    rc, _, err = cli(src, out, "-q")
    assert rc == 0, err
    assert src.read_bytes() == before  # the input is never touched
    assert validator(out) == []
    ref_out, joints, times, want = gltf_outputs(example)

    # UsdSkel's own evaluation of the written skeleton reproduces the glTF path's joints
    stage = Usd.Stage.Open(str(out))
    got, names, (skel_q, skin_q, c) = usdskel_joint_positions(stage, times)
    assert sorted(names) == sorted(joints)
    order = [names.index(j) for j in joints]
    err_mm = np.linalg.norm(got[order] - want, axis=-1).max() * 1000
    assert err_mm < 0.1, f"{example} {variant}: UsdSkel joints {err_mm:.4f} mm from the glTF path"

    # and its linear-blend skinning of the hand mesh matches the rig's skinning of those joints
    rig = load_rig("adult_right")
    ref_world = np.moveaxis(api.read(ref_out).sample_world(joints, times), 0, 1)  # (T, 26, 4, 4) in JOINTS order
    rest_points = UsdGeom.Mesh(skin_q.GetPrim()).GetPointsAttr().Get()
    tcps = stage.GetTimeCodesPerSecond()
    xf = UsdGeom.XformCache()
    for k in range(0, len(times), max(1, len(times) // 6)):
        code = Usd.TimeCode(float(times[k]) * tcps)
        xf.SetTime(code)
        pts = Vt.Vec3fArray(rest_points)
        assert skin_q.ComputeSkinnedPoints(skel_q.ComputeSkinningTransforms(code), pts, code)
        sw = c @ np.array(xf.GetLocalToWorldTransform(skel_q.GetPrim())).T
        v = np.array(pts, dtype=np.float64) @ sw[:3, :3].T + sw[:3, 3]
        assert np.abs(v - rig.skin(ref_world[k])).max() < 1e-4

    # everything the input held is kept, animated as before, and the record carries the figures
    a, b = api.read(src), api.read(out)
    src_stage = Usd.Stage.Open(str(src))
    for prim in src_stage.Traverse():
        assert stage.GetPrimAtPath(prim.GetPath()), prim.GetPath()
    nodes = a.node_names()
    assert np.abs(b.sample_world(nodes, times) - a.sample_world(nodes, times)).max() < 1e-9
    rec, ref_rec = b.summary()["hoconv"], api.read(ref_out).summary()["hoconv"]
    assert rec["object"] == ref_rec["object"] and rec["package"]["sha256"] == ref_rec["package"]["sha256"]
    for key in ("contact_error_mm", "penetration_max_mm", "slip_mm"):
        assert rec["metrics"][key] == pytest.approx(ref_rec["metrics"][key], abs=0.05), key
    assert stage.GetPrimAtPath(f"{stage.GetDefaultPrim().GetPath()}/hoconv_right_hand").IsA(UsdSkel.Root)


def test_usd_conversion_is_deterministic(tmp_path, cli):
    src = write_from_gltf(EXAMPLES / "camera_zoom.glb", tmp_path / "camera.usda")
    outs = []
    for name in ("a.usda", "b.usda"):
        assert cli(src, tmp_path / name, "-q")[0] == 0
        outs.append((tmp_path / name).read_bytes())
    assert outs[0] == outs[1]


@pytest.mark.parametrize("example", ["camera_zoom", "cup_pour", "pestle_crush"])
def test_usd_to_glb_and_glb_to_usd(tmp_path, cli, gltf_outputs, validator, node_clients, example):
    """Across formats: a USD input written as .glb, and a .glb input written as .usda, give the
    glTF path's hand; the object, its meshes and its animation come across, and both outputs
    pass their validators (three.js loads the .glb with the skinned hand and a full-length clip)."""
    from clients import describe_errors, three_load, validate

    _, joints, times, want = gltf_outputs(example)
    glb = api.read(EXAMPLES / f"{example}.glb")
    src = write_from_gltf(EXAMPLES / f"{example}.glb", tmp_path / f"{example}.usda")
    from_usd, from_glb = tmp_path / "from_usd.glb", tmp_path / "from_glb.usda"
    rc, _, err = cli(src, from_usd)
    assert rc == 0, err
    assert cli(EXAMPLES / f"{example}.glb", from_glb, "-q")[0] == 0
    for path in (from_usd, from_glb):
        out = api.read(path)
        got = out.sample_world(joints, times)[..., :3, 3]
        assert np.linalg.norm(got - want, axis=-1).max() < 1e-4, path.name
        # the object node and its animation came across (mesh prims of the USD are extra nodes)
        nodes = [n for n in glb.node_names() if n in out.node_names()]
        assert len(nodes) == len(glb.node_names())
        if example != "camera_zoom":  # its STEP channel is resampled for USD (from_gltf): exact only at samples
            assert np.abs(out.sample_world(nodes, times) - glb.sample_world(nodes, times)).max() < 1e-6
        assert out.tagged_objects() == glb.tagged_objects()
    assert validator(from_glb) == []
    report = validate(from_usd)
    assert report["numErrors"] == 0 and report["numWarnings"] == 0, describe_errors(report)
    scene = three_load(from_usd)
    assert scene["ok"] and scene["skinnedMeshes"] and scene["skinnedMeshes"][0]["bones"] == 26
    assert max(a["duration"] for a in scene["animations"]) == pytest.approx(glb.time_range()[1], abs=1e-3)
    n_meshes = sum(1 for n in glb.doc.json["nodes"] if "mesh" in n)
    assert len(api.read(from_usd).doc.json["meshes"]) == n_meshes + 1  # the object's parts + the hand


def test_usd_nan_sample_is_refused(tmp_path, cli):
    src = write_from_gltf(EXAMPLES / "cup_pour.glb", tmp_path / "cup.usda")
    layer = Sdf.Layer.FindOrOpen(str(src))
    stage = Usd.Stage.Open(layer)
    prim = next(p for p in stage.Traverse() if p.GetCustomDataByKey("hoconv"))
    op = next(o for o in UsdGeom.Xformable(prim).GetOrderedXformOps()
              if o.GetNumTimeSamples() and o.GetOpType() == UsdGeom.XformOp.TypeTranslate)
    t = op.GetAttr().GetTimeSamples()[1]
    v = op.GetAttr().Get(t)
    v[0] = float("nan")
    op.GetAttr().Set(v, t)
    layer.Save()
    out = tmp_path / "out.usda"
    rc, _, err = cli(src, out)
    assert rc == 2 and "NaN" in err and str(src.name) in err and len(err.strip().splitlines()) == 1
    assert not out.exists() and not list(tmp_path.glob(".out.usda*"))


def test_copy_across_formats_names_what_is_dropped(tmp_path, cli, khronos_samples):
    """``hoconv copy in.glb out.usda`` converts; a skinned sample's skin is named in one warning;
    back to .glb, every node's animated world transform is kept."""
    sample = next(p for p in khronos_samples if api.read(p).doc.json.get("skins"))
    out = tmp_path / "sample.usda"
    rc, _, err = cli("copy", sample, out)
    assert rc == 0, err
    warn = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(warn) == 1 and "glTF -> USD: not carried over" in warn[0] and "1 skin" in warn[0]
    a = api.read(sample)
    back = api.read(api.copy(out, tmp_path / "back.glb"))
    names = [n for n in a.node_names() if not n.startswith("#")]
    t = np.linspace(*a.time_range(), 9) if a.animation_names() else [0.0]
    usd_names = [Tf.MakeValidIdentifier(n) for n in names]  # USD prim names are identifiers
    assert set(usd_names) <= set(back.node_names())
    assert np.abs(back.sample_world(usd_names, t) - a.sample_world(names, t)).max() < 1e-5
