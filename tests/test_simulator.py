"""Structured-light simulator (issue 3): sensor model, capture layout, ground truth, CLI."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from hoconv.cli import main
from hoconv.hand import FINGERS, JOINT_INDEX
from hoconv_plugins.structured_light import demos
from hoconv_plugins.structured_light.contact import finger_vertices
from hoconv_plugins.structured_light.recorder import record
from hoconv_plugins.structured_light.sensor import (LABEL_BACKGROUND, SceneMesh, StructuredLightSensor,
                                                    sensor_params, sigma_z)


def _box(ext, centre, dynamic=True):
    m = trimesh.creation.box(extents=ext)
    m.apply_translation(centre)
    return SceneMesh("box", np.asarray(m.vertices), np.asarray(m.faces), (0.5, 0.5, 0.5), LABEL_BACKGROUND, dynamic)


def _sensor(noise="default", **kw):
    return StructuredLightSensor(sensor_params(noise, camera_position=(0.0, 0.0, 0.0),
                                               camera_target=(0.0, 0.0, -1.0), **kw))


@pytest.mark.parametrize("z", [0.6, 1.0, 1.5, 2.2])
def test_axial_noise_on_a_plane_matches_nguyen(z):
    s = _sensor()
    f = s.render([_box((20, 20, 0.01), (0, 0, -z - 0.005))], np.random.default_rng(0))
    patch = f.depth_mm[200:280, 280:360].astype(np.float64) / 1000.0
    assert (patch > 0).all()
    fitted = patch.std()
    model = float(sigma_z(s.p, z))
    assert abs(fitted - model) / model < 0.2, (fitted, model)
    assert abs(patch.mean() - z) < 3 * model


def test_shadow_is_on_the_side_away_from_the_projector():
    s = _sensor("none")
    wall = _box((20, 20, 0.01), (0, 0, -1.5), dynamic=False)
    post = _box((0.06, 0.4, 0.06), (0, 0, -0.8))
    f = s.render([wall, post], np.random.default_rng(0))
    row = f.depth_mm[240]
    post_px = np.flatnonzero((row > 0) & (row < 1000))
    left, right = post_px.min(), post_px.max()
    holes = np.flatnonzero(row == 0)
    # projector at +x (right): the shadow is a band of holes left of the post, none on its right
    expected = s.p.fx * s.p.baseline * (1 / 0.83 - 1 / 1.5)  # disparity difference, px
    band = holes[(holes < left) & (holes > left - 2 * expected)]
    assert len(band) > 0.7 * expected
    assert not np.any((holes > right) & (holes < right + expected))
    assert f.shadow.sum() > 0


def test_quantisation_steps_match_f_times_b():
    s = _sensor("none")
    m = trimesh.creation.box(extents=(4, 4, 0.01))
    m.apply_transform(trimesh.transformations.rotation_matrix(np.radians(35), [0, 1, 0]))
    m.apply_translation((0, 0, -1.3))
    f = s.render([SceneMesh("p", np.asarray(m.vertices), np.asarray(m.faces), (0.5, 0.5, 0.5), 0)],
                 np.random.default_rng(0))
    z = f.depth_mm[f.depth_mm > 0].astype(np.float64) / 1000.0
    fb = s.p.fx * s.p.baseline
    k = np.rint(fb / z * 8)
    assert np.abs(z - fb / (k / 8)).max() <= 0.0005 + 1e-9
    assert len(np.unique(k)) > 20  # a tilted plane spans many disparity steps


def test_impossible_sensor_parameters(tmp_path, capsys):
    out = tmp_path / "cap"
    assert main(["simulate", "cup", "grasp-lift-release", "-o", str(out), "--sensor", "baseline=-0.075"]) == 2
    assert "baseline" in capsys.readouterr().err
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args,needle", [(["nope", "hold"], "unknown object"), (["cup", "nope"], "unknown demo"),
                                         (["pestle", "hold", "--noise", "loud"], "unknown noise preset")])
def test_bad_input_exits_2_without_output(tmp_path, capsys, args, needle):
    out = tmp_path / "cap"
    assert main(["simulate", *args, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def test_non_empty_output_needs_force(tmp_path, capsys):
    out = tmp_path / "cap"
    out.mkdir()
    (out / "x").write_text("keep")
    assert main(["simulate", "pestle", "hold", "-o", str(out), "--frames", "1"]) == 2
    assert (out / "x").read_text() == "keep"
    assert main(["simulate", "pestle", "hold", "-o", str(out), "--frames", "1", "--force", "-q"]) == 0
    assert not (out / "x").exists() and (out / "capture.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap"]


def test_list(capsys):
    assert main(["simulate", "--list", "--json"]) == 0
    listing = json.loads(capsys.readouterr().out)
    assert set(listing) == {"phone", "camera", "cup", "pestle"}
    assert "open-dial-close" in listing["phone"] and "zoom-out-in" in listing["camera"]


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "camera"
    record("camera", "zoom-out-in", out, seed=5, frames=12, progress=False)
    return out


def test_capture_layout(capture):
    cap = json.loads((capture / "capture.json").read_text())
    assert cap["frames"] == 12 and cap["fps"] == 30 and len(cap["timestamps"]) == 12
    assert cap["object"] == "camera" and cap["seed"] == 5 and cap["sensor"]["params"]["baseline"] == 0.075
    intr = json.loads((capture / "intrinsic.json").read_text())
    assert intr["width"] == 640 and intr["intrinsic_matrix"][0] == 525 and intr["intrinsic_matrix"][6] == 319.5
    d = np.asarray(Image.open(capture / "depth" / "000011.png"))
    c = np.asarray(Image.open(capture / "color" / "000011.png"))
    assert d.dtype == np.uint16 and d.shape == (480, 640) and (d == 0).any() and (d > 0).mean() > 0.5
    assert c.dtype == np.uint8 and c.shape == (480, 640, 3)
    gt = np.load(capture / "groundtruth" / "frames.npz")
    assert gt["joints_world"].shape == (12, 26, 3) and gt["hand_angles"].shape == (12, 20)
    labels = json.loads((capture / "labels.json").read_text())
    assert labels["frames"][0]["frame"] == 0 and len(labels["frames"][0]["joints_camera"]) == 26


def test_groundtruth_joints_reproject_onto_hand_depth(capture):
    cap = json.loads((capture / "capture.json").read_text())
    pose = np.array(cap["camera_pose"])
    K = np.array(json.loads((capture / "intrinsic.json").read_text())["intrinsic_matrix"]).reshape(3, 3).T
    gt = np.load(capture / "groundtruth" / "frames.npz")
    good = total = near = 0
    for i in range(0, 12, 3):
        depth = np.asarray(Image.open(capture / "depth" / f"{i:06d}.png")).astype(np.float64) / 1000
        inv = np.linalg.inv(pose)
        c = gt["joints_world"][i] @ inv[:3, :3].T + inv[:3, 3]
        uv = (c @ K.T)[:, :2] / c[:, 2:3]
        for (u, v), z in zip(np.rint(uv).astype(int), c[:, 2]):
            win = depth[v - 2:v + 3, u - 2:u + 3]
            win = win[win > 0]
            total += 1
            # the joint lies inside the hand: its pixel sees hand skin just in front of it (or, when
            # the curled fingers hide it, the hand's knuckles closer to the sensor), never the table
            # or wall behind it
            good += bool(win.size) and bool(np.any((win > z - 0.12) & (win < z + 0.005)))
            near += bool(win.size) and bool(np.any((win > z - 0.02) & (win < z + 0.002)))
    assert good / total > 0.9, (good, total)
    assert near / total > 0.3, (near, total)  # the visible joints: skin within a segment radius


def test_same_seed_same_bytes(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    record("pestle", "hold", a, seed=9, frames=2, progress=False)
    record("pestle", "hold", b, seed=9, frames=2, progress=False)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len(files) == 9
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    c = tmp_path / "c"
    record("pestle", "hold", c, seed=10, frames=2, progress=False)
    assert (a / "depth/000000.png").read_bytes() != (c / "depth/000000.png").read_bytes()


def _frames_to_check(d, stride):
    idx = set(range(0, d.n_frames, stride))
    for name, start, dur, _ in d.timeline.phases:  # every contact phase, at its end
        if name.startswith(("press", "hold_", "push")):
            idx.add(min(int((start + dur * 0.99) * d.fps), d.n_frames - 1))
    return sorted(idx)


@pytest.mark.parametrize("object_id,demo,stride", [("phone", "open-dial-close", 40), ("camera", "zoom-out-in", 12),
                                                   ("cup", "grasp-lift-release", 12), ("pestle", "hold", 1)])
def test_groundtruth_contacts_hold(object_id, demo, stride):
    d = demos.get_demo(object_id, demo, seed=3)
    assert 1 <= d.n_frames and (object_id == "pestle" or 100 <= d.n_frames <= 400)
    pressed = 0
    for i in _frames_to_check(d, stride):
        f = d.frame(i)
        jw = d.hand.pose(f.wrist, f.angles)
        tips = np.stack([jw[JOINT_INDEX[f"{x}_tip"], :3, 3] for x in FINGERS])
        assert d.sdf(tips, f.object_pose, f.articulations).min() > -0.001, (i, f.phase)
        for finger, target, kind in f.contacts:
            tip = jw[JOINT_INDEX[f"{finger}_tip"], :3, 3]
            if kind in ("press", "push"):
                site = target if target in d.obj.sites else None
                if site:
                    p, _ = d.obj.site_world(site, f.object_pose, f.articulations)
                    assert np.linalg.norm(tip - p) < 0.001, (i, f.phase, target)
                    pressed += kind == "press"
            else:
                dist = d.sdf(finger_vertices(d.hand, jw, finger), f.object_pose, f.articulations).min()
                assert abs(dist) < 0.001, (i, finger)
    if object_id in ("phone", "camera"):
        assert pressed > 0


@pytest.mark.parametrize("object_id,demo", [("phone", "open-dial-close"), ("camera", "zoom-out-in"),
                                            ("cup", "grasp-lift-release")])
def test_demonstrations_move_like_a_hand(object_id, demo):
    """No ground-truth joint moves more than 40 mm between frames at 30 Hz (1.2 m/s): the phone's
    regrip used to re-seat the palm every frame and jumped 12 cm where the seat switched faces."""
    from hoconv_plugins.structured_light.demos import get_demo

    d = get_demo(object_id, demo, 0)
    joints = np.stack([d.hand.pose(f.wrist, f.angles)[:, :3, 3] for f in map(d.frame, range(d.n_frames))])
    step = np.linalg.norm(np.diff(joints, axis=0), axis=-1).max()
    assert step < 0.040, f"{object_id}: a joint moves {step * 1000:.1f} mm in one frame"


@pytest.mark.parametrize("object_id,demo", [(o, n) for o, dd in demos.DEMOS.items() for n in dd])
def test_hand_skin_stays_out_of_the_object(object_id, demo):
    """Every 2nd frame of every bundled demo (seed 0): no skin vertex of the hand is more than 2.5 mm
    inside the object (the phone's thumb used to run through the 8 mm body, 4 mm deep; a grip's
    palm or finger pad pressed ~2 mm into the object, as the cup's withdrawal brushes it, is skin
    giving way, not a hand through the object)."""
    d = demos.get_demo(object_id, demo, 0)
    worst = 0.0, None
    for i in range(0, d.n_frames, 2):
        f = d.frame(i)
        v, _ = d.hand.surface(d.hand.pose(f.wrist, f.angles))
        depth = -float(d.sdf(v, f.object_pose, f.articulations).min())
        worst = max(worst, (depth, (i, f.phase)), key=lambda w: w[0])
    assert worst[0] <= 0.0025, f"{object_id}: the hand is {worst[0] * 1000:.1f} mm inside at {worst[1]}"


def test_phone_hand_skin_stays_out_at_another_seed():
    """The phone demonstration at seed 3, every 2nd frame: no skin vertex of the hand more than 2 mm
    inside the phone (the thumb used to go through the swinging display in flip_open 3.7 mm deep, and
    the regrip's index through it in push_close), and every pressed key / pushed named site under
    the thumb's tip within 1 mm."""
    d = demos.get_demo("phone", "open-dial-close", 3)
    worst = 0.0, None
    for i in range(0, d.n_frames, 2):
        f = d.frame(i)
        jw = d.hand.pose(f.wrist, f.angles)
        v, _ = d.hand.surface(jw)
        depth = -float(d.sdf(v, f.object_pose, f.articulations).min())
        worst = max(worst, (depth, (i, f.phase)), key=lambda w: w[0])
        for finger, target, kind in f.contacts:
            if target in d.obj.sites:  # keys, display_edge ("display_screen" is no named site)
                p, _ = d.obj.site_world(target, f.object_pose, f.articulations)
                assert np.linalg.norm(jw[JOINT_INDEX[f"{finger}_tip"], :3, 3] - p) < 0.001, (i, f.phase, target)
    assert worst[0] <= 0.002, f"the hand is {worst[0] * 1000:.1f} mm inside the phone at {worst[1]}"


def test_a_demonstration_is_recorded_from_its_own_sensor_view(tmp_path):
    # the camera demo is filmed from the index finger's side (its sensor_view); --sensor overrides
    # it, a vector as x,y,z
    from hoconv_plugins.structured_light.demos import ZoomOutIn
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["-q", "simulate", "camera", "zoom-out-in", "-o", str(a), "--frames", "1"]) == 0
    meta = json.loads((a / "capture.json").read_text())
    assert tuple(meta["sensor"]["params"]["camera_position"]) == ZoomOutIn.sensor_view["camera_position"]
    assert np.allclose(np.array(meta["camera_pose"])[:3, 3], ZoomOutIn.sensor_view["camera_position"])
    assert main(["-q", "simulate", "camera", "zoom-out-in", "-o", str(b), "--frames", "1",
                 "--sensor", "camera_position=0.1,0.45,0.6"]) == 0
    meta = json.loads((b / "capture.json").read_text())
    assert meta["sensor"]["params"]["camera_position"] == [0.1, 0.45, 0.6]
    # overriding another parameter keeps the demonstration's view
    b2 = tmp_path / "b2"
    assert main(["-q", "simulate", "camera", "zoom-out-in", "-o", str(b2), "--frames", "1",
                 "--sensor", "camera_target=0,0.12,0"]) == 0
    p = json.loads((b2 / "capture.json").read_text())["sensor"]["params"]
    assert tuple(p["camera_position"]) == ZoomOutIn.sensor_view["camera_position"] and p["camera_target"] == [0, 0.12, 0]
    # the other demonstrations keep the default view
    from hoconv_plugins.structured_light.sensor import SensorParams
    c = tmp_path / "c"
    assert main(["-q", "simulate", "cup", "grasp-lift-release", "-o", str(c), "--frames", "1"]) == 0
    pos = json.loads((c / "capture.json").read_text())["sensor"]["params"]["camera_position"]
    assert tuple(pos) == SensorParams().camera_position


def test_a_sensor_vector_that_is_not_numbers_is_refused(tmp_path, capsys):
    out = tmp_path / "cap"
    for bad in ("camera_position=0,a,1", "camera_position=1,2"):
        assert main(["simulate", "cup", "grasp-lift-release", "-o", str(out), "--sensor", bad]) == 2
        err = capsys.readouterr().err
        assert "camera_position" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
        assert not out.exists()
