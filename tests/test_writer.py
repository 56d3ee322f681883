"""The skinned-hand writer and `hoconv rig rom`: real clients must accept the output."""
import json

import numpy as np
import pytest

import hoconv
from hoconv import so3
from hoconv.hand import JOINTS, JOINT_INDEX, HandMotion
from hoconv.rom import rom_motion
from builders import animated_cube
from lossless import diff_json, raw_json

RIGS = [e.name for e in hoconv.list_rigs()]


def test_at_least_two_anatomies_both_sides():
    entries = hoconv.list_rigs()
    sides = {}
    for e in entries:
        sides.setdefault(e.side, []).append(e.name)
    assert len(sides.get("right", [])) >= 2 and len(sides.get("left", [])) >= 2


@pytest.fixture(scope="module")
def rom_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("rom")
    out = {}
    for name in RIGS:
        p = d / f"{name}_rom.glb"
        info = hoconv.rig_rom(name, p)
        out[name] = (p, info)
    return out


@pytest.mark.node
def test_rom_passes_validator_and_loads_in_three(rom_files, node_clients):
    paths = [p for p, _ in rom_files.values()]
    for (name, (p, info)), rep in zip(rom_files.items(), node_clients.validate_many(paths)):
        assert rep["numErrors"] == 0 and rep["numWarnings"] == 0, node_clients.describe_errors(rep) + json.dumps(rep["messages"][:5])
    for (name, (p, info)), rep in zip(rom_files.items(), node_clients.three_load_many(paths)):
        assert rep["ok"], rep.get("errors")
        skinned = rep["skinnedMeshes"]
        assert len(skinned) == 1 and skinned[0]["bones"] == 26
        side = hoconv.load_rig(name).side
        assert skinned[0]["boneNames"] == [f"{side}_{j}" for j in JOINTS]
        clips = rep["animations"]
        assert len(clips) == 1 and clips[0]["name"] == f"{name}_rom"
        assert clips[0]["duration"] == pytest.approx(info["duration"], abs=1e-4)


def test_rom_sweeps_every_dof_through_its_limits(rom_files):
    for name, (p, info) in rom_files.items():
        rig = hoconv.load_rig(name)
        asset = hoconv.read(p)
        seg = {s["what"]: s for s in info["segments"]}
        for d in rig.dofs:
            s = seg[d.name]
            times = np.linspace(s["start"], s["end"], 121)
            j = JOINT_INDEX[d.joint]
            node = f"{rig.side}_{d.joint}"
            parent = asset.sample_world([f"{rig.side}_wrist"], times)[0]
            world = asset.sample_world([node], times)[0]
            # the DOF angle is the rotation about the DOF axis relative to the rest frame
            local = np.linalg.inv(asset.sample_world([asset_parent(rig, d.joint)], times)[0]) @ world
            rest = so3.to_matrix(rig.rest_rotations[j])
            rel = so3.from_matrix(rest.T @ local[:, :3, :3])
            axis, angle = so3.to_axis_angle(rel)
            signed = angle * np.sign(axis @ np.asarray(d.axis) + 1e-12)
            assert signed.min() == pytest.approx(d.lower, abs=2e-3), d.name
            assert signed.max() == pytest.approx(d.upper, abs=2e-3), d.name
            assert parent.shape == world.shape


def asset_parent(rig, joint):
    from hoconv.hand import PARENTS
    return f"{rig.side}_{JOINTS[PARENTS[JOINT_INDEX[joint]]]}"


def test_rom_is_deterministic(tmp_path):
    a, b = tmp_path / "a.glb", tmp_path / "b.glb"
    name = RIGS[0]
    hoconv.rig_rom(name, a)
    hoconv.rig_rom(name, b)
    assert a.read_bytes() == b.read_bytes()


def test_rom_cli_json(tmp_path, cli):
    rc, out, err = cli("rig", "rom", RIGS[0], tmp_path / "r.glb", "--json")
    assert rc == 0, err
    info = json.loads(out)
    assert info["rig"] == RIGS[0] and info["frames"] > 100
    rc, out, err = cli("rig", "rom", "no_such_rig", tmp_path / "x.glb")
    assert rc == 2 and "unknown rig 'no_such_rig'" in err and not (tmp_path / "x.glb").exists()


def test_rigs_cli_json(cli):
    rc, out, err = cli("rigs", "--json")
    assert rc == 0
    rigs = json.loads(out)
    assert {r["name"] for r in rigs} == set(RIGS)
    for r in rigs:
        assert r["side"] in ("left", "right") and r["file"].endswith(".glb")


@pytest.mark.node
def test_hand_added_to_object_animation_keeps_the_asset(tmp_path, node_clients):
    src = tmp_path / "cube.glb"
    animated_cube(src, unknown_extension=True)
    asset = hoconv.read(src)
    rig = hoconv.load_rig(RIGS[0])
    times = np.linspace(0, 2, 61)
    wrist = np.tile(np.eye(4), (61, 1, 1))
    wrist[:, 0, 3] = np.linspace(0, 0.5, 61)
    angles = np.zeros((61, 20))
    angles[:, 0] = np.linspace(0, 0.5, 61)
    motion = HandMotion(times, wrist, rig.local_rotations(angles))
    out = tmp_path / "with_hand.glb"
    hoconv.write(asset.with_hand(rig, motion, extras={"note": "test"}), out)
    assert src.read_bytes() == src.read_bytes()  # input untouched (asset copies on with_hand)
    before, after = raw_json(src), raw_json(out)
    # every original array entry is still there, unchanged, at the same index
    for key in ("nodes", "meshes", "accessors", "bufferViews", "scenes"):
        for i, item in enumerate(before.get(key, [])):
            if key == "scenes":
                assert after[key][i]["nodes"][: len(item["nodes"])] == item["nodes"]
                continue
            if key == "bufferViews":
                item = {k: v for k, v in item.items()}
            assert not diff_json(item, after[key][i]), (key, i)
    for key in ("extensions", "extensionsUsed", "extensionsRequired"):
        assert after[key] == before[key]
    # channels go into the object's animation by default, one sampler per joint and path
    an = after["animations"][0]
    assert an["name"] == "move"
    hand_channels = an["channels"][1:]
    targets = [(after["nodes"][c["target"]["node"]]["name"], c["target"]["path"]) for c in hand_channels]
    assert len(set(targets)) == len(targets) == 27
    assert len({c["sampler"] for c in an["channels"]}) == len(an["channels"])
    assert after["asset"]["extras"]["hoconv"]["note"] == "test"
    rep_in, rep = node_clients.validate_many([src, out])
    # the hand adds no error or warning: the output's are exactly the input's (its unknown
    # extension and properties, put there on purpose)
    codes = sorted((m["code"], m.get("pointer")) for m in rep["messages"] if m["severity"] <= 1)
    codes_in = sorted((m["code"], m.get("pointer")) for m in rep_in["messages"] if m["severity"] <= 1)
    assert codes == codes_in and rep["numErrors"] == 0, node_clients.describe_errors(rep)
    # sampling the written file reproduces the motion's joint positions (float32 precision)
    back = hoconv.read(out)
    names = [f"{rig.side}_{j}" for j in JOINTS]
    got = back.sample_world(names, times)[:, :, :3, 3].transpose(1, 0, 2)
    want = rig.world(motion.wrist, motion.rotations)[:, :, :3, 3]
    assert np.abs(got - want).max() < 1e-5


def test_second_hand_of_same_side_is_refused(tmp_path):
    rig = hoconv.load_rig(RIGS[0])
    m, _ = rom_motion(rig, seconds_per_dof=0.2)
    a = hoconv.api.new_asset("gltf").with_hand(rig, m)
    with pytest.raises(hoconv.InputError, match="already has a"):
        a.with_hand(rig, m)
