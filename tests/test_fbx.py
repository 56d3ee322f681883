"""FBX through Blender (plugins/fbx_blender).

Tests marked ``blender`` run Blender (bpy in its own interpreter): ``ensure_blender()`` installs it
into the private venv on first use (``pip install bpy``, a few minutes) or takes ``HOCONV_BLENDER``.
If Blender cannot be had they fail when ``CI`` is set and are skipped otherwise. The crash, hang
and missing-Blender tests use fake executables and need no Blender.
"""
from __future__ import annotations

import json
import os
import stat
import textwrap
from pathlib import Path

import numpy as np
import pytest

import clients
from hoconv import api
from hoconv.hand import JOINTS, PARENTS
from hoconv.rig import load_rig
from hoconv.rom import rom_motion
from hoconv_plugins.fbx_blender import blender as bl

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
RIG = "adult_right"


# ---------------------------------------------------------------------------------------------
# fixtures
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def blender_exe():
    """A working Blender (installed on first use). Fails in CI, skips elsewhere, if impossible."""
    try:
        b = bl.ensure_blender()
        bl.run_script("noop", {}, what="starting", blender=b)
    except bl.BlenderError as e:
        if clients.in_ci():
            pytest.fail(f"Blender is needed for the FBX tests and CI is set: {e}")
        pytest.skip(f"no Blender: {e}")
    return b


@pytest.fixture
def one_line():
    def check(rc, out, err, *needles):
        assert rc == 2, (rc, out, err)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1, err
        assert "Traceback" not in err
        for n in needles:
            assert n in lines[0], lines[0]
        return lines[0]
    return check


def _no_output(folder: Path, name: str):
    left = [p.name for p in folder.iterdir() if p.name == name or p.name.startswith(f".{name}.")]
    assert not left, f"partial output left behind: {left}"


def _report(fbx: Path, times=(), export_glb: Path | None = None) -> dict:
    args = {"input": str(fbx), "times": [float(t) for t in times]}
    if export_glb is not None:
        args["export_glb"] = str(export_glb)
    return bl.run_script("report_fbx", args, what="re-importing the FBX")


AUTHOR = textwrap.dedent('''
    """Author a small object animation in Blender: a 10 cm box (tagged) moving along +X while its
    lid (a child) opens about X; 0..60 frames at 30 fps, take 'open_lid'."""
    import json, sys
    import bpy
    a = json.loads(sys.argv[sys.argv.index("--") + 1])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.fps = 30
    sc.frame_start, sc.frame_end = 0, 60
    sc.name = "open_lid"
    bpy.ops.mesh.primitive_cube_add(size=0.1, location=(0, 0, 0))
    box = bpy.context.active_object
    box.name = "box"
    if a["tag"]:
        box["hoconv"] = json.dumps({"object": "box", "note": "authored in Blender"})
    bpy.ops.mesh.primitive_cube_add(size=0.1, location=(0, 0, 0.06))
    lid = bpy.context.active_object
    lid.name = "lid"
    lid.parent = box
    for f, x, ang in ((0, 0.0, 0.0), (30, 0.2, 0.5), (60, 0.4, 1.2)):
        box.location = (x, 0.1 * x, 0.05)
        box.keyframe_insert("location", frame=f)
        lid.rotation_euler = (ang, 0, 0)
        lid.keyframe_insert("rotation_euler", frame=f)
    bpy.ops.export_scene.fbx(filepath=a["output"], use_custom_props=True, bake_anim=True, add_leaf_bones=False,
                             apply_scale_options="FBX_SCALE_ALL", bake_anim_use_all_actions=False,
                             bake_anim_use_nla_strips=False)
    json.dump({"ok": True}, open(a["result"], "w"))
''')


def _author(tmp_path: Path, name: str, tag: bool = True) -> Path:
    script = tmp_path / "author_box.py"
    script.write_text(AUTHOR)
    out = tmp_path / name
    bl.run_script(str(script), {"output": str(out), "tag": tag}, what="authoring a test FBX")
    assert out.is_file()
    return out


# ---------------------------------------------------------------------------------------------
# the hand in FBX: hoconv rig rom adult_right out.fbx, re-imported into Blender
# ---------------------------------------------------------------------------------------------
@pytest.mark.blender
@pytest.mark.node
def test_rig_rom_fbx_reimports_with_armature_skin_and_action(blender_exe, tmp_path, cli, node_clients):
    out = tmp_path / "rom.fbx"
    rc, so, err = cli("rig", "rom", RIG, out)
    assert rc == 0, err
    assert out.read_bytes().startswith(b"Kaydara FBX Binary  \x00")

    rig = load_rig(RIG)
    motion, _ = rom_motion(rig, fps=30.0, seconds_per_dof=1.0)
    frames = np.unique(np.r_[np.arange(0, len(motion.times), 23), len(motion.times) - 1])
    times = motion.times[frames]
    glb = tmp_path / "reimported.glb"
    rep = _report(out, times, export_glb=glb)

    # the armature with the rig's bones and hierarchy
    assert len(rep["armatures"]) == 1, rep["armatures"]
    arm = rep["armatures"][0]
    bones = {b["name"]: b["parent"] for b in arm["bones"]}
    assert set(bones) == set(rig.node_names)
    for j, name in enumerate(JOINTS):
        parent = None if PARENTS[j] < 0 else f"{rig.side}_{JOINTS[PARENTS[j]]}"
        assert bones[f"{rig.side}_{name}"] == parent, name
    assert json.loads(rep["objects"][arm["name"]]["props"]["hoconv"]) == {"hand": "right", "rig": RIG}

    # a skinned mesh: every vertex weighted to the rig's bones, deformed by that armature
    assert len(rep["meshes"]) == 1
    mesh = rep["meshes"][0]
    assert mesh["armature_modifiers"] == [arm["name"]]
    assert mesh["parent"] == arm["name"]
    assert mesh["vertices"] == len(rig.vertices)
    assert mesh["weighted_vertices"] == mesh["vertices"]
    assert set(mesh["vertex_groups"]) <= set(rig.node_names)
    assert mesh["polygons"] == len(rig.faces)

    # an action with a key on every frame of the clip
    acts = [a for a in rep["actions"] if a["users"] > 0]
    assert [a["name"] for a in acts] == [rep["objects"][arm["name"]]["action"]]
    act = acts[0]
    assert act["keyframes_min"] == act["keyframes_max"] == len(motion.times)
    assert act["frame_range"] == [0.0, float(len(motion.times) - 1)]
    assert rep["fps"] == 30.0

    # its keyframes put the joints where the rig's forward kinematics does (within 1 mm)
    want = rig.world(motion.wrist, motion.rotations)[frames][..., :3, 3]
    got = np.array([rep["samples"]["bones"][arm["name"]][f"{rig.side}_{j}"] for j in JOINTS]).transpose(1, 0, 2)
    err_m = np.linalg.norm(got - want, axis=-1)
    assert err_m.max() < 1e-3, f"joint position error {err_m.max() * 1000:.4f} mm"
    # and the FBX joints carry the rig's joint frames (OpenXR axes), not a per-bone re-orientation
    want_rot = rig.world(motion.wrist, motion.rotations)[frames][..., :3, :3]
    got_m = np.array([rep["samples"]["bone_matrices"][arm["name"]][f"{rig.side}_{j}"] for j in JOINTS])
    assert np.abs(got_m.transpose(1, 0, 2, 3)[..., :3, :3] - want_rot).max() < 1e-4

    # Blender's glTF export of the re-imported scene passes the Khronos validator
    report = node_clients.validate(glb)
    assert report["numErrors"] == 0, node_clients.describe_errors(report)


@pytest.mark.blender
def test_fbx_output_reads_back_through_hoconv(blender_exe, tmp_path, cli):
    """hoconv's own FBX read back by hoconv: same joints, the hoconv record and joint tags restored."""
    fbx = tmp_path / "rom.fbx"
    assert cli("rig", "rom", RIG, fbx, "--seconds-per-dof", "0.2")[0] == 0
    asset = api.read(fbx)
    assert asset.format == "fbx" and asset.path == fbx
    s = asset.summary()
    assert s["hoconv"]["hands"][0]["rig"] == RIG and s["hoconv"]["rom"]["frames"] > 0
    tags = {n["name"]: n.get("hoconv") for n in s["nodes"]}
    assert tags["right_index_tip"] == {"joint": "index_tip"}
    assert s["skins"] and s["skins"][0]["joints"] == 26

    rig = load_rig(RIG)
    motion, _ = rom_motion(rig, fps=30.0, seconds_per_dof=0.2)
    want = rig.world(motion.wrist, motion.rotations)[..., :3, 3]
    world = asset.sample_world(rig.node_names, motion.times).transpose(1, 0, 2, 3)
    assert np.abs(world[..., :3, 3] - want).max() < 1e-3
    # the joint frames are the rig's (OpenXR) frames too, not Blender's bone frames
    want_rot = rig.world(motion.wrist, motion.rotations)[..., :3, :3]
    assert np.abs(world[..., :3, :3] - want_rot).max() < 1e-4

    # the skin read back deforms like the rig's own linear-blend skinning (vertex order may change)
    from scipy.spatial import cKDTree

    doc = asset.doc
    node = next(n for n in doc.json["nodes"] if "skin" in n)
    prim = doc.json["meshes"][node["mesh"]]["primitives"][0]
    pos = doc.read_accessor(prim["attributes"]["POSITION"])
    jnt = doc.read_accessor(prim["attributes"]["JOINTS_0"]).astype(int)
    wgt = doc.read_accessor(prim["attributes"]["WEIGHTS_0"])
    skin = doc.json["skins"][node["skin"]]
    ibm = doc.read_accessor(skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
    names = [doc.json["nodes"][k]["name"] for k in skin["joints"]]
    assert len(pos) == len(rig.vertices)
    for f in (0, len(motion.times) // 2, len(motion.times) - 1):
        m = asset.sample_world(names, [motion.times[f]])[:, 0] @ ibm
        blend = np.einsum("vk,vkij->vij", wgt, m[jnt])
        verts = np.einsum("vij,vj->vi", blend[:, :3, :3], pos) + blend[:, :3, 3]
        ref = rig.skin(rig.world(motion.wrist[f:f + 1], motion.rotations[f:f + 1]))[0]
        dist, _ = cKDTree(ref).query(verts)
        assert dist.max() < 1e-4, f"frame {f}: skinned vertex off by {dist.max() * 1000:.3f} mm"

    glb = tmp_path / "back.glb"
    rc, _, err = cli("copy", fbx, glb)
    assert rc == 0, err
    assert api.read(glb).summary()["hoconv"]["hands"][0]["side"] == "right"


@pytest.mark.blender
def test_object_animation_round_trip_and_determinism(blender_exe, tmp_path, cli):
    """The phone example through FBX and back: node names, the (nested) hoconv tag and every node's
    world transform at every frame and between frames are kept; writing twice gives equal bytes."""
    src = EXAMPLES / "phone_dial.glb"
    a, b = tmp_path / "a.fbx", tmp_path / "b.fbx"
    assert cli("copy", src, a)[0] == 0
    assert cli("copy", src, b)[0] == 0
    assert a.read_bytes() == b.read_bytes(), "FBX output is not deterministic"
    back = tmp_path / "back.glb"
    assert cli("copy", a, back)[0] == 0
    orig, rt = api.read(src), api.read(back)
    assert sorted(orig.node_names()) == sorted(rt.node_names())
    assert orig.tagged_objects() == rt.tagged_objects()
    assert rt.animation_names() == orig.animation_names()
    t = np.linspace(*orig.time_range(), 301)
    wa = orig.sample_world(orig.node_names(), t)
    wb = rt.sample_world(orig.node_names(), t)
    assert np.abs(wa[..., :3, 3] - wb[..., :3, 3]).max() < 1e-5  # 0.01 mm
    assert np.abs(wa[..., :3, :3] - wb[..., :3, :3]).max() < 1e-4


# ---------------------------------------------------------------------------------------------
# object animations authored in Blender
# ---------------------------------------------------------------------------------------------
@pytest.mark.blender
def test_authored_fbx_inspect_and_copy(blender_exe, tmp_path, cli):
    fbx = _author(tmp_path, "box.fbx")
    rc, out, err = cli("inspect", "--json", fbx)
    assert rc == 0, err
    s = json.loads(out)
    assert s["format"] == "fbx"
    assert s["objects"] == [{"node": "box", "object": "box", "note": "authored in Blender"}]
    assert {n["name"] for n in s["nodes"]} == {"box", "lid"}
    (anim,) = s["animations"]
    assert anim["name"] == "open_lid"
    assert anim["start"] == pytest.approx(0.0, abs=1e-6) and anim["end"] == pytest.approx(2.0, abs=1e-4)
    assert set(anim["nodes"]) == {"box", "lid"}
    rc, text, err = cli("inspect", fbx)
    assert rc == 0 and "hoconv object: node 'box' -> 'box'" in text and "open_lid" in text

    glb = tmp_path / "box.glb"
    rc, _, err = cli("copy", fbx, glb)
    assert rc == 0, err
    asset = api.read(glb)
    assert asset.tagged_objects() == [("box", {"object": "box", "note": "authored in Blender"})]
    w = asset.sample_world(["box", "lid"], [0.0, 1.0, 2.0])
    # Blender location (x, 0.1 x, 0.05), Z up  ->  glTF (x, 0.05, -0.1 x), Y up, metres
    for k, x in enumerate((0.0, 0.2, 0.4)):
        assert np.allclose(w[0, k, :3, 3], [x, 0.05, -0.1 * x], atol=1e-6)
    # the lid is 6 cm above the box (Blender +Z = glTF +Y) and turns about X by 0 / 0.5 / 1.2 rad
    for k, ang in enumerate((0.0, 0.5, 1.2)):
        rel = np.linalg.inv(w[0, k]) @ w[1, k]
        assert np.allclose(rel[:3, 3], [0, 0.06, 0], atol=1e-6)
        assert np.arctan2(rel[2, 1], rel[1, 1]) == pytest.approx(ang, abs=1e-5)


@pytest.mark.blender
def test_fbx_without_tagged_object(blender_exe, tmp_path, cli, one_line):
    fbx = _author(tmp_path, "plain.fbx", tag=False)
    rc, out, err = cli("inspect", "--json", fbx)
    assert rc == 0, err
    s = json.loads(out)
    assert s["objects"] == [] and {n["name"] for n in s["nodes"]} == {"box", "lid"}
    assert api.read(fbx).tagged_objects() == []
    # converting it is refused on one line (no tagged object), nothing written
    rc, out, err = cli(fbx, tmp_path / "out.fbx")
    one_line(rc, out, err, "plain.fbx")
    _no_output(tmp_path, "out.fbx")


# ---------------------------------------------------------------------------------------------
# bad input, broken or missing Blender
# ---------------------------------------------------------------------------------------------
def _write(p: Path, data: bytes) -> Path:
    p.write_bytes(data)
    return p


def test_corrupt_fbx_is_refused_before_blender(tmp_path, cli, one_line, monkeypatch):
    """Files that are not binary FBX, or are truncated, are caught by the header check."""
    monkeypatch.setenv("HOCONV_BLENDER", str(tmp_path / "no-blender-needed"))  # would fail if started
    rng = np.random.default_rng(0)
    header = b"Kaydara FBX Binary  \x00\x1a\x00" + (7400).to_bytes(4, "little")
    cases = {
        "empty.fbx": (b"", "empty file"),
        "random.fbx": (rng.bytes(4000), "not an FBX file"),
        "ascii.fbx": (b"; FBX 7.4.0 project file\nFBXHeaderExtension:  {\n}\n", "ASCII FBX"),
        "garbage.fbx": (header + rng.bytes(3000), "corrupt FBX"),
        "header_only.fbx": (header, "truncated FBX"),
        "old.fbx": (b"Kaydara FBX Binary  \x00\x1a\x00" + (6100).to_bytes(4, "little") + bytes(200), "too old"),
    }
    for name, (data, needle) in cases.items():
        f = _write(tmp_path / name, data)
        rc, out, err = cli("copy", f, tmp_path / "out.glb")
        one_line(rc, out, err, name, needle)
        rc, out, err = cli("inspect", f)
        one_line(rc, out, err, name, needle)
    _no_output(tmp_path, "out.glb")


@pytest.mark.blender
def test_corrupt_fbx_is_refused_by_blender(blender_exe, tmp_path, cli, one_line):
    """A file with a valid record structure but garbled content: Blender's importer fails, one line."""
    good = tmp_path / "good.fbx"
    assert cli("copy", EXAMPLES / "phone_dial.glb", good)[0] == 0
    data = bytearray(good.read_bytes())
    truncated = _write(tmp_path / "truncated.fbx", bytes(data[: len(data) // 2]))
    rng = np.random.default_rng(1)
    idx = np.arange(2000, len(data) - 2000, 97)
    data_np = np.frombuffer(bytes(data), np.uint8).copy()
    data_np[idx] = rng.integers(0, 256, len(idx), dtype=np.uint8)
    garbled = _write(tmp_path / "garbled.fbx", data_np.tobytes())
    for f in (truncated, garbled):
        rc, out, err = cli("copy", f, tmp_path / "out.glb")
        one_line(rc, out, err, f.name)
    _no_output(tmp_path, "out.glb")


@pytest.mark.blender
def test_blender_timeout_real(blender_exe, tmp_path, cli, one_line, monkeypatch):
    monkeypatch.setenv("HOCONV_BLENDER_TIMEOUT", "0.01")
    rc, out, err = cli("rig", "rom", RIG, tmp_path / "out.fbx")
    one_line(rc, out, err, "did not finish", "HOCONV_BLENDER_TIMEOUT", "out.fbx")
    _no_output(tmp_path, "out.fbx")


def _fake(tmp_path: Path, body: str) -> Path:
    d = tmp_path / "fakebin"
    d.mkdir(exist_ok=True)
    exe = d / "blender"
    exe.write_text("#!/bin/sh\n" + body + "\n")
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return exe


@pytest.fixture
def small_fbx(tmp_path):
    """A syntactically plausible binary FBX (passes the header check; never given to a real Blender)."""
    rec_end = 27 + 13 + 4
    body = rec_end.to_bytes(4, "little") + bytes(8) + bytes([4]) + b"Test" + bytes(13)
    return _write(tmp_path / "in.fbx", b"Kaydara FBX Binary  \x00\x1a\x00" + (7400).to_bytes(4, "little") + body)


def test_blender_crash_is_reported(tmp_path, cli, one_line, monkeypatch, small_fbx):
    monkeypatch.setenv("HOCONV_BLENDER", str(_fake(tmp_path, "kill -SEGV $$")))
    rc, out, err = cli("inspect", small_fbx)
    one_line(rc, out, err, "crashed", "SIGSEGV")
    rc, out, err = cli("rig", "rom", RIG, tmp_path / "out.fbx")
    one_line(rc, out, err, "crashed", "out.fbx")
    _no_output(tmp_path, "out.fbx")


def test_blender_failure_exit_code_is_reported(tmp_path, cli, one_line, monkeypatch):
    monkeypatch.setenv("HOCONV_BLENDER", str(_fake(tmp_path, "echo 'Error: something broke' >&2; exit 3")))
    rc, out, err = cli("rig", "rom", RIG, tmp_path / "out.fbx")
    one_line(rc, out, err, "exit 3", "something broke")
    _no_output(tmp_path, "out.fbx")


def test_blender_hang_times_out(tmp_path, cli, one_line, monkeypatch, small_fbx):
    pidfile = tmp_path / "hang.pid"
    monkeypatch.setenv("HOCONV_BLENDER", str(_fake(tmp_path, f"echo $$ > {pidfile}; sleep 60")))
    monkeypatch.setenv("HOCONV_BLENDER_TIMEOUT", "1")
    rc, out, err = cli("rig", "rom", RIG, tmp_path / "out.fbx")
    one_line(rc, out, err, "did not finish", "1 s")
    _no_output(tmp_path, "out.fbx")
    pid = int(pidfile.read_text())
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # the hung process was killed, not left behind
    rc, out, err = cli("copy", small_fbx, tmp_path / "out.glb")
    one_line(rc, out, err, "in.fbx", "did not finish")
    _no_output(tmp_path, "out.glb")


def test_missing_blender_says_how_to_install(tmp_path, cli, one_line, monkeypatch, small_fbx):
    monkeypatch.delenv("HOCONV_BLENDER", raising=False)
    monkeypatch.setenv("HOCONV_BLENDER_VENV", str(tmp_path / "no-venv"))
    monkeypatch.setenv("HOCONV_BLENDER_INSTALL", "0")
    rc, out, err = cli("inspect", small_fbx)
    one_line(rc, out, err, "FBX needs Blender", "HOCONV_BLENDER=")
    rc, out, err = cli("rig", "rom", RIG, tmp_path / "out.fbx")
    one_line(rc, out, err, "FBX needs Blender")
    _no_output(tmp_path, "out.fbx")
    assert not (tmp_path / "no-venv").exists()

    monkeypatch.setenv("HOCONV_BLENDER", str(tmp_path / "nowhere" / "blender"))
    rc, out, err = cli("inspect", small_fbx)
    one_line(rc, out, err, "HOCONV_BLENDER=", "does not exist")


def test_failed_install_says_how_to_install(tmp_path, cli, one_line, monkeypatch, small_fbx):
    """pip cannot install (here: a version that does not exist; offline it fails the same way)."""
    monkeypatch.delenv("HOCONV_BLENDER", raising=False)
    monkeypatch.setenv("HOCONV_BLENDER_VENV", str(tmp_path / "venv"))
    monkeypatch.setenv("HOCONV_BPY_REQUIREMENT", "bpy==0.0.1")
    monkeypatch.setenv("PIP_RETRIES", "0")
    rc, out, err = cli("inspect", small_fbx)
    one_line(rc, out, err, "FBX needs Blender", "pip install bpy==0.0.1 failed", "HOCONV_BLENDER=")
    assert not (tmp_path / "venv").exists(), "a failed install must not leave a half-made venv"


def test_plugin_is_registered(cli):
    rc, out, err = cli("plugins", "--json")
    assert rc == 0
    fbx = [p for p in json.loads(out) if p["name"] == "fbx_blender"]
    assert fbx and "hoconv_read_asset" in fbx[0]["hooks"] and "hoconv_write_asset" in fbx[0]["hooks"]
    infos = [f for f in api._formats() if f.name == "fbx"]
    assert infos and infos[0].extensions == (".fbx",) and infos[0].can_read and infos[0].can_write


@pytest.mark.blender
@pytest.mark.parametrize("example", [
    "phone_dial", "pestle_crush", "cup_pour",
    "camera_zoom"])
def test_cross_format_agreement(blender_exe, tmp_path, cli, example):
    """An example as glb, fbx and usda converts to the same hand motion (within 1 mm) whatever the
    input and output formats, and each output carries that motion. Fails while the glTF path
    itself cannot convert the example."""
    from hoconv_plugins.usd.from_gltf import write_from_gltf

    src = EXAMPLES / f"{example}.glb"
    ref = tmp_path / "ref.glb"
    rc, out, err = cli(src, ref)
    if rc != 0:
        pytest.fail(f"the glTF path cannot convert {example}: {err.strip()[:200]}")
    fbx_in = tmp_path / "phone.fbx"
    assert cli("copy", src, fbx_in)[0] == 0
    usd_in = write_from_gltf(src, tmp_path / "in.usda")
    outs = {"fbx->glb": (fbx_in, tmp_path / "from_fbx.glb"), "fbx->fbx": (fbx_in, tmp_path / "from_fbx.fbx"),
            "glb->fbx": (src, tmp_path / "to.fbx"), "fbx->usda": (fbx_in, tmp_path / "from_fbx.usda"),
            "usda->fbx": (usd_in, tmp_path / "from_usd.fbx")}
    for name, (a_in, a_out) in outs.items():
        rc, _, err = cli(a_in, a_out, "-q")
        assert rc == 0, f"{name}: {err.strip()}"
    outs = {k: v[1] for k, v in outs.items()}
    a = api.read(ref)
    hand = a.summary()["hoconv"]["hands"][0]
    joints = [f"{hand['side']}_{j}" for j in JOINTS]
    t = np.linspace(*a.time_range(hand["animation"]), 200)
    want = a.sample_world(joints, t, hand["animation"])[..., :3, 3]
    for name, path in outs.items():
        b = api.read(path)
        got = b.sample_world(joints, t, b.summary()["hoconv"]["hands"][0]["animation"])[..., :3, 3]
        err_mm = np.linalg.norm(got - want, axis=-1).max() * 1000
        assert err_mm < 1.0, f"{name}: joints {err_mm:.3f} mm from the glTF path"
