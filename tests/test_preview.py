"""`hoconv preview`: the contact-sheet renderer plugin (hoconv_plugins.preview)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import hoconv
from hoconv.errors import InputError
from hoconv_plugins.gltf.document import new_document, write_glb
from hoconv_plugins.preview import hoconv_render_preview
from hoconv_plugins.preview.gltf_scene import GltfScene, render_asset
from hoconv_plugins.preview.render import (BACKGROUND, Camera, Framing, Mesh, contact_sheet,
                                           render_frame, render_frames)

FLOAT, UBYTE, USHORT = 5126, 5121, 5123
KHRONOS = Path(__file__).resolve().parent / "data" / "khronos"

RED = [0.9, 0.05, 0.05, 1.0]


# ---------------------------------------------------------------------------------------------
# tiny assets
# ---------------------------------------------------------------------------------------------
def _cube(h=0.5):
    v = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)], dtype=np.float32)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], dtype=np.uint16)
    return v, f


def _material(doc, rgba) -> int:
    doc.json.setdefault("materials", []).append({"pbrMetallicRoughness": {"baseColorFactor": list(rgba)}})
    return len(doc.json["materials"]) - 1


def _indexed_cube_mesh(doc, rgba=RED, h=0.5) -> int:
    v, f = _cube(h)
    pos = doc.add_accessor(v, FLOAT, "VEC3", target=34962, minmax=True)
    idx = doc.add_accessor(f.reshape(-1, 1), USHORT, "SCALAR", target=34963)
    doc.json.setdefault("meshes", []).append(
        {"primitives": [{"attributes": {"POSITION": pos}, "indices": idx, "mode": 4,
                         "material": _material(doc, rgba)}]})
    return len(doc.json["meshes"]) - 1


def _soup_cube_mesh(doc, rgba=(0.1, 0.3, 0.9, 1.0), h=0.5) -> int:
    """The same cube as a non-indexed triangle list (no ``indices``, no ``mode``)."""
    v, f = _cube(h)
    pos = doc.add_accessor(v[f.reshape(-1)], FLOAT, "VEC3", target=34962, minmax=True)
    doc.json.setdefault("meshes", []).append(
        {"primitives": [{"attributes": {"POSITION": pos}, "material": _material(doc, rgba)}]})
    return len(doc.json["meshes"]) - 1


def _translation_anim(doc, node, keys, values):
    tin = doc.add_accessor(np.asarray(keys, dtype=np.float32)[:, None], FLOAT, "SCALAR", minmax=True)
    out = doc.add_accessor(np.asarray(values, dtype=np.float32), FLOAT, "VEC3")
    doc.json.setdefault("animations", []).append(
        {"samplers": [{"input": tin, "output": out}],
         "channels": [{"sampler": 0, "target": {"node": node, "path": "translation"}}]})


def moving_cube(path: Path) -> Path:
    """A red cube moved from x=-2 to x=+2 over one second, next to a static non-indexed blue
    cube (a fixed reference in the picture)."""
    doc = new_document("hoconv-tests")
    doc.json["nodes"] = [{"name": "mover", "mesh": _indexed_cube_mesh(doc)},
                         {"name": "static", "mesh": _soup_cube_mesh(doc), "translation": [0, 0, -2.5]}]
    doc.json["scenes"] = [{"nodes": [0, 1]}]
    doc.json["scene"] = 0
    _translation_anim(doc, 0, [0.0, 1.0], [[-2, 0, 0], [2, 0, 0]])
    write_glb(doc, path)
    return path


def static_scene(path: Path, *, scenes: bool = True) -> Path:
    """Two cubes, one indexed, one not; no animation; a parent transform on one."""
    doc = new_document("hoconv-tests")
    doc.json["nodes"] = [{"name": "root", "children": [1], "translation": [1, 0, 0]},
                         {"name": "a", "mesh": _indexed_cube_mesh(doc), "scale": [1, 2, 1]},
                         {"name": "b", "mesh": _soup_cube_mesh(doc), "translation": [-1.5, 0, 0]}]
    if scenes:
        doc.json["scenes"] = [{"nodes": [0, 2]}]
        doc.json["scene"] = 0
    write_glb(doc, path)
    return path


def _bar(n_rings=9, length=2.0, r=0.15):
    """A square bar along +Y from 0 to ``length`` as ``n_rings`` rings of 4 vertices."""
    ys = np.linspace(0.0, length, n_rings)
    ring = np.array([[r, 0, r], [-r, 0, r], [-r, 0, -r], [r, 0, -r]])
    v = np.concatenate([ring + [0, y, 0] for y in ys]).astype(np.float32)
    f = []
    for i in range(n_rings - 1):
        for k in range(4):
            a, b = 4 * i + k, 4 * i + (k + 1) % 4
            f += [[a, b, b + 4], [a, b + 4, a + 4]]
    f += [[0, 2, 1], [0, 3, 2]]
    top = 4 * (n_rings - 1)
    f += [[top, top + 1, top + 2], [top, top + 2, top + 3]]
    return v, np.array(f, dtype=np.uint16), ys


def skinned_bar(path: Path, *, bend_deg: float = 90.0) -> Path:
    """A two-bone bar: bone0 at the origin, bone1 at y=1 (child), bone1 rotated about Z by
    ``bend_deg`` over one second. The skinned mesh node has a wild transform, which glTF says to
    ignore. The middle ring's influences are split over JOINTS_0/WEIGHTS_0 and JOINTS_1/WEIGHTS_1
    (WEIGHTS_1 as normalized unsigned bytes)."""
    doc = new_document("hoconv-tests")
    v, f, ys = _bar()
    pos = doc.add_accessor(v, FLOAT, "VEC3", target=34962, minmax=True)
    idx = doc.add_accessor(f.reshape(-1, 1), USHORT, "SCALAR", target=34963)
    n = len(v)
    j0 = np.zeros((n, 4), dtype=np.uint8)
    w0 = np.zeros((n, 4), dtype=np.float32)
    j1 = np.zeros((n, 4), dtype=np.uint8)
    w1 = np.zeros((n, 4), dtype=np.uint8)
    y = v[:, 1]
    j0[:, 0] = np.where(y > 1.0 + 1e-6, 1, 0)
    w0[:, 0] = 1.0
    mid = np.abs(y - 1.0) < 1e-6
    w0[mid, 0] = 0.5           # half on bone0 in set 0 ...
    j1[mid, 0] = 1
    w1[mid, 0] = 128           # ... and about half on bone1 in set 1 (renormalised)
    ja0 = doc.add_accessor(j0, UBYTE, "VEC4")
    wa0 = doc.add_accessor(w0, FLOAT, "VEC4")
    ja1 = doc.add_accessor(j1, UBYTE, "VEC4")
    wa1 = doc.add_accessor(w1, UBYTE, "VEC4", normalized=True)
    ibm = np.stack([np.eye(4), np.eye(4)])
    ibm[1, 1, 3] = -1.0  # inverse of bone1's bind world (translate 0, 1, 0)
    ibm_acc = doc.add_accessor(ibm.transpose(0, 2, 1).reshape(2, 16).astype(np.float32), FLOAT, "MAT4")
    mat = _material(doc, (0.2, 0.7, 0.2, 1.0))
    doc.json["meshes"] = [{"primitives": [{"attributes": {
        "POSITION": pos, "JOINTS_0": ja0, "WEIGHTS_0": wa0, "JOINTS_1": ja1, "WEIGHTS_1": wa1},
        "indices": idx, "material": mat}]}]
    doc.json["nodes"] = [
        {"name": "bone0", "children": [1]},
        {"name": "bone1", "translation": [0, 1, 0]},
        {"name": "bar", "mesh": 0, "skin": 0, "translation": [50, 50, 50], "scale": [3, 3, 3]},
    ]
    doc.json["skins"] = [{"joints": [0, 1], "inverseBindMatrices": ibm_acc}]
    doc.json["scenes"] = [{"nodes": [0, 2]}]
    doc.json["scene"] = 0
    half = math.radians(bend_deg) / 2
    tin = doc.add_accessor(np.array([[0.0], [1.0]], dtype=np.float32), FLOAT, "SCALAR", minmax=True)
    rot = doc.add_accessor(np.array([[0, 0, 0, 1], [0, 0, math.sin(half), math.cos(half)]],
                                    dtype=np.float32), FLOAT, "VEC4")
    doc.json["animations"] = [{"samplers": [{"input": tin, "output": rot}],
                               "channels": [{"sampler": 0, "target": {"node": 1, "path": "rotation"}}]}]
    write_glb(doc, path)
    return path


def meshless(path: Path) -> Path:
    doc = new_document("hoconv-tests")
    doc.json["nodes"] = [{"name": "empty"}]
    doc.json["scenes"] = [{"nodes": [0]}]
    write_glb(doc, path)
    return path


def _red_mask(img) -> np.ndarray:
    a = np.asarray(img, dtype=np.int32)
    return (a[..., 0] > 90) & (a[..., 0] - a[..., 1] > 50) & (a[..., 0] - a[..., 2] > 50)


def _centroid(mask) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean(), ys.mean()])


# ---------------------------------------------------------------------------------------------
# the sheet through the API / CLI
# ---------------------------------------------------------------------------------------------
def test_sheet_size_and_motion_direction(tmp_path):
    src = moving_cube(tmp_path / "move.glb")
    out = hoconv.preview(src, tmp_path / "sheet.png", frames=2, size=(96, 72))
    sheet = Image.open(out)
    assert sheet.mode == "RGB"
    pad = 6
    assert sheet.width == 2 * 96 + 3 * pad            # ceil(sqrt(2)) = 2 columns, 1 row
    assert 72 + 2 * pad < sheet.height < 72 + 2 * pad + 60  # + title and label lines
    a = np.asarray(sheet)
    left, right = a[:, : sheet.width // 2], a[:, sheet.width // 2:]
    ml, mr = _red_mask(left), _red_mask(right)
    assert ml.sum() > 30 and mr.sum() > 30
    # +X world is to the right in the 3/4 view: the cube moves right within its cell
    dx = _centroid(mr)[0] - _centroid(ml)[0]
    assert dx > 15, dx


def test_frames_grid_layout(tmp_path):
    src = moving_cube(tmp_path / "move.glb")
    sheet = Image.open(hoconv.preview(src, tmp_path / "s.png", frames=5, size=(40, 30)))
    assert sheet.width == 3 * 40 + 4 * 6               # ceil(sqrt(5)) = 3 columns, 2 rows
    assert sheet.height > 2 * 30 + 3 * 6


def test_motion_matches_frame_times(tmp_path):
    asset = hoconv.read(moving_cube(tmp_path / "move.glb"))
    images, times = render_asset(asset, 3, (120, 90), return_depth=True)
    assert np.allclose(times, [0.0, 0.5, 1.0])
    xs = [_centroid(_red_mask(img))[0] for img, _ in images]
    assert xs[0] < xs[1] < xs[2]
    for img, depth in images:
        assert img.shape == (90, 120, 3) and img.dtype == np.uint8
        assert depth.shape == (90, 120) and np.isfinite(depth).sum() > 100


def test_output_is_deterministic(tmp_path):
    src = skinned_bar(tmp_path / "bar.glb")
    a = hoconv.preview(src, tmp_path / "a.png", frames=4, size=(80, 60)).read_bytes()
    b = hoconv.preview(src, tmp_path / "b.png", frames=4, size=(80, 60)).read_bytes()
    assert a == b
    assert a[:8] == b"\x89PNG\r\n\x1a\n"


def test_meshless_asset_exits_2_and_leaves_no_png(tmp_path, cli):
    src = meshless(tmp_path / "x.glb")
    rc, out, err = cli("preview", src, "-o", tmp_path / "y.png")
    assert rc == 2
    assert "has no meshes to preview" in err and str(src) in err
    assert not (tmp_path / "y.png").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.glb"]  # no temp file either


def test_cli_preview_writes_png(tmp_path, cli):
    src = moving_cube(tmp_path / "move.glb")
    rc, out, err = cli("preview", src, "-o", tmp_path / "p.png", "--frames", "3", "--size", "64x48")
    assert rc == 0, err
    assert Image.open(tmp_path / "p.png").width == 2 * 64 + 3 * 6


def test_bad_size_is_a_usage_error(tmp_path, cli):
    src = moving_cube(tmp_path / "move.glb")
    rc, out, err = cli("preview", src, "-o", tmp_path / "p.png", "--size", "4x4")
    assert rc == 2 and "too small" in err
    assert not (tmp_path / "p.png").exists()


def test_hook_declines_other_assets(tmp_path):
    assert hoconv_render_preview(asset=object(), out_path=tmp_path / "z.png",
                                 options={"frames": 2, "size": (32, 32)}) is None


# ---------------------------------------------------------------------------------------------
# scene content: static scenes, skinning, primitive modes
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("scenes", [True, False])
def test_static_scene_all_frames_equal(tmp_path, scenes):
    asset = hoconv.read(static_scene(tmp_path / "static.glb", scenes=scenes))
    images, times = render_asset(asset, 3, (80, 60))
    assert np.all(times == 0.0)
    assert all(np.array_equal(images[0], im) for im in images[1:])
    assert (np.abs(images[0].astype(int) - BACKGROUND).sum(axis=2) > 60).sum() > 200  # something drawn
    sc = GltfScene(asset)
    verts = np.concatenate([m.vertices for m in sc.meshes(sc.worlds([0.0]), 0)])
    # node a: scale (1, 2, 1) under root's +1 x; node b: -1.5 x
    assert np.isclose(verts[:, 1].max(), 1.0) and np.isclose(verts[:, 0].max(), 1.5)
    assert np.isclose(verts[:, 0].min(), -2.0)


def test_skinned_bar_bends(tmp_path):
    asset = hoconv.read(skinned_bar(tmp_path / "bar.glb"))
    sc = GltfScene(asset)
    w = sc.worlds([0.0, 1.0])
    rest, bent = sc.meshes(w, 0)[0].vertices, sc.meshes(w, 1)[0].vertices
    v, _, ys = _bar()
    # the node's own transform (translation 50, scale 3) is ignored: rest pose == bind pose
    assert np.allclose(rest, v, atol=1e-5)
    top = np.abs(v[:, 1] - 2.0) < 1e-6
    # bone1 turned +90 deg about Z at (0, 1, 0): the top ring centre goes to (-1, 1, 0)
    assert np.allclose(bent[top].mean(axis=0), [-1.0, 1.0, 0.0], atol=1e-5)
    low = v[:, 1] < 1.0 - 1e-6
    assert np.allclose(bent[low], v[low], atol=1e-6)
    # middle ring: ~half bone0, ~half bone1 (split over JOINTS_0/JOINTS_1), renormalised
    mid = np.abs(v[:, 1] - 1.0) < 1e-6
    w1 = (128 / 255) / (0.5 + 128 / 255)
    ang = math.radians(90.0)
    rotated = np.c_[-(v[mid, 1] - 1) * math.sin(ang) + v[mid, 0] * math.cos(ang),
                    1 + v[mid, 0] * math.sin(ang) + (v[mid, 1] - 1) * math.cos(ang), v[mid, 2]]
    assert np.allclose(bent[mid], (1 - w1) * v[mid] + w1 * rotated, atol=1e-5)
    images, _ = render_asset(asset, 2, (80, 60))
    assert (images[0] != images[1]).any(axis=2).sum() > 100


def test_strips_fans_and_points(tmp_path):
    doc = new_document("hoconv-tests")
    quad = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=np.float32)
    pos = doc.add_accessor(quad, FLOAT, "VEC3", minmax=True)
    fan_idx = doc.add_accessor(np.array([[0], [1], [3], [2]], dtype=np.uint16), USHORT, "SCALAR")
    doc.json["meshes"] = [{"primitives": [{"attributes": {"POSITION": pos}, "mode": 5},
                                          {"attributes": {"POSITION": pos}, "mode": 6, "indices": fan_idx},
                                          {"attributes": {"POSITION": pos}, "mode": 0}]},
                          {"primitives": [{"attributes": {"POSITION": pos}, "mode": 1}]}]
    doc.json["nodes"] = [{"mesh": 0}, {"mesh": 1}]
    write_glb(doc, tmp_path / "modes.glb")
    sc = GltfScene(hoconv.read(tmp_path / "modes.glb"))
    assert [len(p.triangles) for p in sc.prims[0]] == [2, 2] and sc.prims[1] == []
    assert sc.prims[0][0].triangles.tolist() == [[0, 1, 2], [1, 2, 3]]
    assert sc.prims[0][1].triangles.tolist() == [[0, 1, 3], [0, 3, 2]]
    # only point/line primitives: nothing to draw
    doc.json["nodes"] = [{"mesh": 1}]
    write_glb(doc, tmp_path / "lines.glb")
    with pytest.raises(InputError, match="has no meshes to preview"):
        GltfScene(hoconv.read(tmp_path / "lines.glb"))


# ---------------------------------------------------------------------------------------------
# the reusable renderer (no glTF)
# ---------------------------------------------------------------------------------------------
def test_render_depth_and_colours_with_intrinsics():
    # camera at the origin looking down +Z (OpenCV axes), a quad at z = 5 covering the view
    K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    cam = Camera.from_intrinsics(K, (64, 48))
    quad = Mesh([[-3.5, -3.5, 5], [3.5, -3.5, 5], [3.5, 3.5, 5], [-3.5, 3.5, 5]], [[0, 1, 2], [0, 2, 3]],
                color=[[1, 0, 0], [0, 0, 1]])
    img, depth = render_frame([quad], cam, (64, 48), return_depth=True)
    assert img.shape == (48, 64, 3) and np.allclose(depth, 5.0, atol=1e-4)
    # per-face colours: the two triangles split along the diagonal
    assert img[5, 58, 0] > 150 > img[5, 58, 2] and img[42, 5, 2] > 150 > img[42, 5, 0]
    # vertex colours are interpolated and multiplied
    vq = Mesh(quad.vertices, quad.triangles, color=(1, 1, 1),
              vertex_colors=[[1, 1, 1], [1, 1, 1], [0, 0, 0], [0, 0, 0]])
    img2 = render_frame([vq], cam, (64, 48))
    assert img2[2, 32].sum() > img2[45, 32].sum() + 100  # white at y = -3.5 (top rows), dark below
    # nothing in view: background, infinite depth
    empty, d2 = render_frame([], cam, (64, 48), return_depth=True)
    assert np.all(empty == BACKGROUND) and np.isinf(d2).all()


def test_render_frames_callable_and_framing():
    v, f = _cube()
    frames = lambda k: [Mesh(v + [2.0 * k, 0, 0], f, (0.9, 0.05, 0.05))]  # noqa: E731
    fr = Framing((64, 48))
    for k in range(3):
        fr.add(frames(k)[0].vertices)
    cam = fr.camera()
    out = render_frames(frames, cam, (64, 48), n_frames=3, ground=fr.ground())
    assert len(out) == 3
    masks = [_red_mask(im) for im in out]
    assert all(m.sum() > 20 for m in masks)
    # everything is inside the frame (the camera frames all frames together)
    for m in masks:
        assert not (m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any())
    xs = [_centroid(m)[0] for m in masks]
    assert xs[0] < xs[1] < xs[2]
    with pytest.raises(ValueError):
        render_frames(frames, cam, (64, 48))  # a callable needs n_frames


def test_contact_sheet_layout():
    ims = [np.full((20, 30, 3), 40 * i, dtype=np.uint8) for i in range(7)]
    sheet = contact_sheet(ims, [f"#{i}" for i in range(7)], "title")
    assert sheet.size[0] == 3 * 30 + 4 * 6
    a = np.asarray(sheet)
    assert (a == 240).all(axis=2).any()  # the last image is in there
    plain = contact_sheet(ims[:4])  # no labels, no title: just the grid
    assert plain.size == (2 * 30 + 3 * 6, 2 * 20 + 3 * 6)


# ---------------------------------------------------------------------------------------------
# real third-party files
# ---------------------------------------------------------------------------------------------
def test_khronos_box_animated(tmp_path):
    asset = hoconv.read(KHRONOS / "BoxAnimated.glb")
    images, times = render_asset(asset, 4, (120, 90))
    assert np.isclose(times[-1], asset.time_range()[1])
    assert (images[0] != images[1]).any(axis=2).sum() > 100  # the inner box moved / turned
    out = hoconv.preview(KHRONOS / "BoxAnimated.glb", tmp_path / "box.png", frames=4, size=(120, 90))
    assert Image.open(out).width == 2 * 120 + 3 * 6


def test_khronos_rigged_simple(tmp_path):
    asset = hoconv.read(KHRONOS / "RiggedSimple.glb")
    sc = GltfScene(asset)
    t0, t1 = asset.time_range()
    w = sc.worlds([t0, (t0 + t1) / 2])
    a, b = sc.meshes(w, 0)[0].vertices, sc.meshes(w, 1)[0].vertices
    assert np.abs(a - b).max() > 0.5  # the cylinder bends half-way through
    images, _ = render_asset(asset, 3, (120, 90))
    assert (images[0] != images[1]).any(axis=2).sum() > 100
