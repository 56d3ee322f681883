"""Self-test of the assert_lossless helper (tests/lossless.py): it passes hoconv's copies of the
Khronos samples and catches every kind of loss it is meant to catch."""
import json
import struct

import pytest

import hoconv
import lossless


def _read_glb(path):
    data = path.read_bytes()
    (jlen,) = struct.unpack_from("<I", data, 12)
    tree = json.loads(data[20:20 + jlen])
    (blen,) = struct.unpack_from("<I", data, 20 + jlen)
    return tree, bytearray(data[28 + jlen: 28 + jlen + blen])


def _write_glb(path, tree, payload):
    js = json.dumps(tree).encode()
    js += b" " * (-len(js) % 4)
    payload = bytes(payload) + b"\0" * (-len(payload) % 4)
    total = 12 + 8 + len(js) + 8 + len(payload)
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<II", len(js), 0x4E4F534A) + js
                     + struct.pack("<II", len(payload), 0x004E4942) + payload)


@pytest.mark.parametrize("chain", [[".glb"], [".gltf"], [".gltf", ".glb"], [".glb", ".gltf", ".glb"]],
                         ids=lambda c: "->".join(x.lstrip(".") for x in c))
def test_copies_of_khronos_samples_are_lossless(tmp_path, khronos_sample, chain, assert_lossless):
    prev = khronos_sample
    for k, ext in enumerate(chain):
        out = tmp_path / f"step{k}{ext}"
        hoconv.copy(prev, out)
        assert_lossless(prev, out)  # each step
        prev = out
    assert_lossless(khronos_sample, prev)  # and end to end
    assert_lossless(prev, khronos_sample)  # symmetric


def test_identical_file_is_lossless(khronos_sample, assert_lossless):
    assert_lossless(khronos_sample, khronos_sample)


def test_rich_gltf_copies_are_lossless(tmp_path, assert_lossless):
    from builders import rich_asset

    src = rich_asset(tmp_path / "rich")
    for chain in ([".glb"], [".gltf"], [".gltf", ".glb"], [".glb", ".gltf"]):
        prev = src
        for ext in chain:
            out = tmp_path / f"{prev.stem}_x{ext}"
            hoconv.copy(prev, out)
            prev = out
        assert_lossless(src, prev)


def _mutants():
    """(id, mutate(tree, payload), expected substring of the difference)"""
    def rename(t, p):
        t["nodes"][0]["name"] = "renamed"

    def drop_extras(t, p):
        t["asset"]["extras"] = {"x": 1}

    def add_key(t, p):
        t["nodes"][0]["extras"] = {"new": True}

    def number(t, p):
        t["accessors"][0]["max"][0] += 1e-6

    def flip_byte(t, p):
        acc = t["accessors"][0]
        bv = t["bufferViews"][acc["bufferView"]]
        p[bv.get("byteOffset", 0) + acc.get("byteOffset", 0)] ^= 0xFF

    def flip_padding(t, p):  # bytes of a bufferView no accessor reads still count
        bv = t["bufferViews"][0]
        t["bufferViews"].append({"buffer": 0, "byteOffset": bv.get("byteOffset", 0), "byteLength": 4})
        p[bv.get("byteOffset", 0)] ^= 1

    def drop_animation(t, p):
        t["animations"][0]["channels"].pop()

    def view_offset(t, p):
        v = max(t["bufferViews"], key=lambda v: v.get("byteOffset", 0))
        v["byteOffset"] -= 4

    def int_to_bool(t, p):
        t["scene"] = True if t.get("scene") == 1 else t.get("scene", 0)
        t["scenes"][0]["extras"] = {"flag": 1}

    return [
        ("rename", rename, "/nodes/0/name"),
        ("asset-extras", drop_extras, "/asset/extras"),
        ("added-key", add_key, "added in output"),
        ("number", number, "/accessors/0/max/0"),
        ("accessor-byte", flip_byte, "/accessors/0: data bytes differ"),
        ("view-bytes", flip_padding, "bufferViews"),
        ("channel", drop_animation, "/animations/0/channels"),
        ("view-offset", view_offset, "/byteOffset"),
        ("extras", int_to_bool, "/scenes/0/extras"),
    ]


@pytest.mark.parametrize("name,mutate,expect", _mutants(), ids=[m[0] for m in _mutants()])
def test_detects_loss(tmp_path, khronos_dir, name, mutate, expect):
    src = khronos_dir / "BoxAnimated.glb"
    tree, payload = _read_glb(src)
    mutate(tree, payload)
    bad = tmp_path / "mutant.glb"
    _write_glb(bad, tree, payload)
    problems = lossless.compare(src, bad)
    assert problems, "mutation not detected"
    assert any(expect in p for p in problems), problems
    with pytest.raises(AssertionError, match="not a lossless copy"):
        lossless.assert_lossless(src, bad)


def test_bool_is_not_number(tmp_path):
    assert lossless.diff_json({"a": 1}, {"a": True})
    assert lossless.diff_json({"a": [1, 2]}, {"a": [1, 2, 3]})
    assert not lossless.diff_json({"a": 1}, {"a": 1.0})  # same JSON number after parsing
    assert lossless.diff_json({"a": "1"}, {"a": 1})


def test_detects_lost_image(tmp_path):
    from builders import rich_asset

    src = rich_asset(tmp_path / "rich")
    out = tmp_path / "out.glb"
    hoconv.copy(src, out)
    tree, payload = _read_glb(out)
    im = tree["images"][0]
    view = tree["bufferViews"][im["bufferView"]]
    payload[view["byteOffset"] + 8] ^= 0xFF  # inside the PNG
    _write_glb(out, tree, payload)
    problems = lossless.compare(src, out)
    assert any("/images/0: image bytes differ" in p for p in problems), problems
