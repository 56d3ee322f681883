"""The independent consumers (Khronos validator, three.js) accept the Khronos samples and
hoconv's copies of them, and three.js sees the same scene in a copy as in the original."""
import subprocess

import pytest

import clients
import hoconv

pytestmark = pytest.mark.node


def test_validator_accepts_khronos_samples(khronos_samples):
    for report in clients.validate_many(khronos_samples):
        assert report["numErrors"] == 0, clients.describe_errors(report)
        assert "error" not in report


def test_validator_reports_errors():
    """The validator client does report problems (so 0 errors above means something)."""
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        bad = Path(d) / "bad.gltf"
        bad.write_text('{"asset": {"version": "2.0"}, "nodes": [{"mesh": 3}]}')
        missing = Path(d) / "ext.gltf"
        missing.write_text('{"asset": {"version": "2.0"}, "buffers": [{"uri": "nope.bin", "byteLength": 4}]}')
        r_bad, r_missing = clients.validate_many([bad, missing])
    assert r_bad["numErrors"] >= 1 and "UNRESOLVED_REFERENCE" in clients.error_codes(r_bad), r_bad
    assert r_missing["numErrors"] >= 1, r_missing


def test_three_loads_rigged_simple(khronos_dir):
    r = clients.three_load(khronos_dir / "RiggedSimple.glb")
    assert r["ok"], r["errors"]
    assert r["errors"] == []
    [skinned] = r["skinnedMeshes"]
    assert skinned["bones"] == 2
    assert skinned["boneNames"] == ["Bone", "Bone001"]
    assert skinned["vertexCount"] > 0
    assert len(r["animations"]) >= 1
    clip = r["animations"][0]
    assert clip["tracks"] >= 1 and clip["duration"] > 0


def test_three_loads_box_animated(khronos_dir):
    r = clients.three_load(khronos_dir / "BoxAnimated.glb")
    assert r["ok"], r["errors"]
    assert r["meshes"] == 2 and r["skinnedMeshes"] == []
    assert r["animations"] and r["animations"][0]["tracks"] == 2


def test_three_reports_broken_file(tmp_path):
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00\x10\x00\x00\x00xxxx")
    r = clients.three_load(bad)
    assert not r["ok"] and r["errors"]


@pytest.mark.parametrize("via", ["glb", "gltf", "gltf->glb"])
def test_hoconv_copies_validate_and_load_identically(tmp_path, khronos_sample, hoconv_exe, via,
                                                     assert_lossless):
    src = khronos_sample
    stem = src.stem
    if via == "glb":
        steps = [tmp_path / f"{stem}.glb"]
    elif via == "gltf":
        steps = [tmp_path / f"{stem}.gltf"]
    else:
        steps = [tmp_path / f"{stem}.gltf", tmp_path / f"{stem}.glb"]
    prev = src
    for out in steps:
        proc = subprocess.run([hoconv_exe, "copy", str(prev), str(out)], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        prev = out
    out = steps[-1]
    assert_lossless(src, out)

    v_src, v_out = clients.validate_many([src, out])
    assert v_out["numErrors"] == 0, clients.describe_errors(v_out)
    # no new warnings / infos either: the copy is the same asset
    assert sorted(m["code"] for m in v_out["messages"]) == sorted(m["code"] for m in v_src["messages"])

    t_src, t_out = clients.three_load_many([src, out])
    assert t_src["ok"] and t_out["ok"], (t_src["errors"], t_out["errors"])
    assert clients.three_signature(t_out) == clients.three_signature(t_src)


def test_textured_gltf_with_external_files_and_its_copies(tmp_path, assert_lossless):
    """External .bin buffers and an external PNG (relative URIs, one with a space) resolve in both
    clients; hoconv's .glb and .gltf copies look the same to three.js and stay valid."""
    from builders import rich_asset

    src = rich_asset(tmp_path / "rich")
    outs = [tmp_path / "rich.glb", tmp_path / "rich_copy.gltf"]
    for out in outs:
        hoconv.copy(src, out)
        assert_lossless(src, out)
    reports = clients.validate_many([src, *outs])
    for r in reports:
        assert r["numErrors"] == 0 and "error" not in r, clients.describe_errors(r)
        assert sorted(clients.error_codes(r, clients.WARNING)) == sorted(clients.error_codes(reports[0], clients.WARNING))
    loads = clients.three_load_many([src, *outs])
    for r in loads:
        assert r["ok"], r["errors"]
        assert r["textures"] == [{"slot": "map", "name": "tex", "mime": "image/png", "width": 1, "height": 1,
                                  "byteLength": r["textures"][0]["byteLength"]}]
        assert clients.three_signature(r) == clients.three_signature(loads[0])
