"""hoconv copy keeps everything: JSON semantically equal, accessor/image bytes equal."""
import shutil
from pathlib import Path

import pytest

import hoconv
from builders import animated_cube, rich_asset
from lossless import assert_lossless, raw_json

KHRONOS = Path(__file__).parent / "data" / "khronos"
SAMPLES = sorted(KHRONOS.glob("*.glb"))


@pytest.mark.parametrize("sample", SAMPLES, ids=[p.stem for p in SAMPLES])
@pytest.mark.parametrize("ext", [".glb", ".gltf"])
def test_khronos_samples_roundtrip(sample, ext, tmp_path):
    out = tmp_path / f"copy{ext}"
    hoconv.copy(sample, out)
    assert_lossless(sample, out)
    back = tmp_path / "back.glb"
    hoconv.copy(out, back)
    assert_lossless(sample, back)
    # glb -> glb keeps the JSON tree exactly and the binary chunk exactly
    if ext == ".glb":
        assert raw_json(out) == raw_json(sample)


def test_unknown_extension_is_kept(tmp_path):
    src = tmp_path / "ext.glb"
    animated_cube(src, unknown_extension=True)
    for ext in (".glb", ".gltf"):
        out = tmp_path / f"out{ext}"
        hoconv.copy(src, out)
        assert_lossless(src, out)
        tree = raw_json(out)
        assert tree["extensionsRequired"] == ["EXT_hoconv_test_unknown"]
        assert tree["extensions"]["EXT_hoconv_test_unknown"] == {"payload": [1, 2, 3], "nested": {"a": None}}
        assert tree["nodes"][0]["unknownNodeKey"] == {"deep": [1.5, "s"]}
        assert tree["asset"]["unknownAssetKey"] is True
        assert tree["nodes"][0]["extras"] == {"hoconv": {"object": "cube"}, "note": "keep me"}


def test_external_buffers_images_sparse_scenes(tmp_path):
    src = rich_asset(tmp_path / "src")
    out_glb = tmp_path / "out" / "rich.glb"
    out_glb.parent.mkdir()
    hoconv.copy(src, out_glb)
    assert_lossless(src, out_glb)
    tree = raw_json(out_glb)
    assert len(tree["buffers"]) == 1 and "uri" not in tree["buffers"][0]
    assert tree["images"][0]["mimeType"] == "image/png" and "uri" not in tree["images"][0]
    assert tree["scene"] == 1 and [s["name"] for s in tree["scenes"]] == ["first", "second"]
    # the .glb stands alone: moving it away from the source folder changes nothing
    alone = tmp_path / "alone.glb"
    shutil.move(out_glb, alone)
    out_gltf = tmp_path / "rich2.gltf"
    hoconv.copy(alone, out_gltf)
    assert_lossless(alone, out_gltf)
    # a .gltf is written self-contained
    t2 = raw_json(out_gltf)
    assert all(b["uri"].startswith("data:") for b in t2["buffers"])
    # sparse accessor values survive: read through the API
    asset = hoconv.read(out_gltf)
    vals = asset.doc.read_accessor(6)
    assert vals.tolist() == [[0, 0, 0], [0, 0, 0.5], [0, 0, 0], [0, 0, 0.25]]


def test_unknown_extension_keeps_buffer_indices_in_glb(tmp_path):
    """An unknown extension might refer to buffers by index: the GLB keeps every buffer where it
    was (others embedded as data URIs) instead of merging them."""
    src = rich_asset(tmp_path / "src", vendor_extension=True)
    out = tmp_path / "rich.glb"
    hoconv.copy(src, out)
    assert_lossless(src, out)
    tree = raw_json(out)
    assert len(tree["buffers"]) == 2 and "uri" not in tree["buffers"][0]
    assert tree["buffers"][1]["uri"].startswith("data:application/octet-stream;base64,")
    assert tree["images"][0]["uri"].startswith("data:image/png;base64,")
    assert tree["extensions"] == {"VENDOR_unknown_thing": {"table": [[1, 2], [3, 4]]}}
    assert tree["nodes"][3]["extensions"] == {"VENDOR_unknown_thing": {"n": 1}}


def test_gltf_to_gltf_with_external_resources(tmp_path):
    src = rich_asset(tmp_path / "src")
    out = tmp_path / "o.gltf"
    hoconv.copy(src, out)
    assert_lossless(src, out)


def test_copy_is_deterministic(tmp_path):
    src = rich_asset(tmp_path / "src")
    a, b = tmp_path / "a.glb", tmp_path / "b.glb"
    hoconv.copy(src, a)
    hoconv.copy(src, b)
    assert a.read_bytes() == b.read_bytes()
    c, d = tmp_path / "c.gltf", tmp_path / "d.gltf"
    hoconv.copy(a, c)
    hoconv.copy(a, d)
    assert c.read_bytes() == d.read_bytes()


def test_in_place_rewrites_atomically(tmp_path):
    src = tmp_path / "in.glb"
    animated_cube(src)
    before = src.read_bytes()
    with pytest.raises(hoconv.UsageError, match="output is the input file"):
        hoconv.copy(src, src)
    assert src.read_bytes() == before
    hoconv.copy(src, src, in_place=True)
    assert src.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.glb"]
