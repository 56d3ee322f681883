"""Capture ingest (issue 4): each training stage, the whole `hoconv train`, no peeking, bad input."""
from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from hoconv import api, package
from hoconv.cli import main
from hoconv.errors import InputError
from hoconv_plugins.capture_ingest import capture as capmod
from hoconv_plugins.capture_ingest import geometry, intervals, skin, states
from hoconv_plugins.capture_ingest.handmodel import SEG_PARENT, SEGMENTS, HandModel
from hoconv_plugins.capture_ingest.tracking import Tracker, min_sum_tree, predict

from golden import values_close

FRAMES = 72  # the camera demo's first lens transition is near frame 57


@pytest.fixture(scope="module")
def camera_capture(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("cap") / "camera"
    api.simulate("camera", "zoom-out-in", d, seed=0, noise="default", frames=FRAMES, progress=False)
    return d


@pytest.fixture(scope="module")
def trained(camera_capture, tmp_path_factory):
    out = tmp_path_factory.mktemp("pkg") / "camera.hopkg"
    rep = tmp_path_factory.mktemp("report")
    code = main(["-q", "train", str(camera_capture), "-o", str(out), "--report", str(rep)])
    assert code == 0
    return out, rep


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


# -- stage 1: skin ---------------------------------------------------------------------------------
def test_skin_model_finds_the_labelled_hand(camera_capture):
    cap = capmod.open_capture(camera_capture)
    lab = cap.label_frames()[0]
    uvz = cap.project(lab["joints_world"])
    m = skin.fit(cap.color(0), cap.depth(0), uvz[:, :2], uvz[:, 2])
    mask = m.segment(cap.color(0), cap.depth(0))
    uv = np.rint(uvz[:, :2]).astype(int)
    near = np.zeros_like(mask)
    for u, v in uv:
        near[max(v - 2, 0):v + 3, max(u - 2, 0):u + 3] = True
    assert (mask & near).any()
    assert m.background_rate < 0.01
    # the mask is the hand (+ forearm), not the scene: a small part of the image
    assert 0.002 < mask.mean() < 0.08


# -- stage 2: hand model + tracking -----------------------------------------------------------------
def test_the_pressing_finger_is_in_the_camera_capture_s_view(camera_capture):
    # the camera demonstration's sensor view: while the index finger presses the button (frames
    # 20-45) the depth at its joints' pixels is the finger's own surface (within its radius and
    # a margin, in front of the joint), not skin or body far in front of it
    from hoconv.hand import JOINT_INDEX
    cap = capmod.open_capture(camera_capture)
    g = np.load(camera_capture / "groundtruth" / "frames.npz")
    J = [JOINT_INDEX[n] for n in ("index_intermediate", "index_distal")]
    seen = []
    for f in range(20, 46):
        d = cap.depth(f)
        uvz = cap.project(g["joints_world"][f][J])
        for (u, v, z) in uvz:
            win = d[int(v) - 2:int(v) + 3, int(u) - 2:int(u) + 3]
            win = win[win > 0]
            seen.append(len(win) > 0 and 0.0 <= z - np.median(win) < 0.02)
    assert np.mean(seen) > 0.9


def test_hand_model_kinematics_and_label_fit(camera_capture):
    cap = capmod.open_capture(camera_capture)
    hm = HandModel(cap.hand_model)
    gt = np.load(camera_capture / "groundtruth" / "frames.npz")
    x = hm.x_from(gt["wrist"][0], gt["hand_angles"][0])
    assert np.abs(hm.joints(x) - gt["joints_world"][0]).max() < 1e-6
    xf = hm.fit_joints(cap.label_frames()[0]["joints_world"])
    assert np.linalg.norm(hm.joints(xf) - gt["joints_world"][0], axis=1).mean() < 0.004
    assert len(SEGMENTS) == 16 and SEG_PARENT[0] == -1


def test_min_sum_tree_is_exact():
    rng = np.random.default_rng(3)
    parent = (-1, 0, 1, 0, 3)
    S = 4
    unary = [rng.random(S) for _ in parent]
    pair = {s: rng.random((S, S)) for s in range(1, len(parent))}
    best, arg = np.inf, None
    for idx in np.ndindex(*(S,) * len(parent)):
        c = sum(unary[s][idx[s]] for s in range(len(parent))) + sum(pair[s][idx[parent[s]], idx[s]] for s in pair)
        if c < best:
            best, arg = c, idx
    assert tuple(min_sum_tree(unary, pair, parent)) == arg


def test_tracker_follows_the_hand(camera_capture):
    cap = capmod.open_capture(camera_capture)
    hm = HandModel(cap.hand_model)
    gt = np.load(camera_capture / "groundtruth" / "frames.npz")
    lab = cap.label_frames()[0]
    uvz = cap.project(lab["joints_world"])
    sk = skin.fit(cap.color(0), cap.depth(0), uvz[:, :2], uvz[:, 2])
    tr = Tracker(hm, cap)
    xs = [hm.fit_joints(lab["joints_world"])]
    tr.anchor = xs[0][6:].copy()
    err = []
    for i in range(1, 12):
        x, obs = tr.step(predict(xs[-2:]), xs[-1], sk.segment(cap.color(i), cap.depth(i)), cap.depth(i))
        xs.append(x)
        err.append(np.linalg.norm(hm.joints(x) - gt["joints_world"][i], axis=1).mean())
    assert np.mean(err) < 0.010 and np.max(err) < 0.02


# -- stage 3: geometry ---------------------------------------------------------------------------
def test_icp_recovers_a_known_pose():
    obj = geometry.declared_object("camera")
    from scipy.spatial.transform import Rotation
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.03, -0.05, 0.02]).as_matrix()
    T[:3, 3] = [0.004, -0.003, 0.005]
    src = obj.rigid_pts[::3] @ T[:3, :3].T + T[:3, 3]
    est, rmse, _ = geometry.icp(src, obj.rigid_pts, obj.rigid_nrm, np.eye(4), iterations=40, trim=1.0)
    assert np.allclose(est @ T, np.eye(4), atol=2e-3)


def test_canonical_mesh_is_order_independent():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    f = np.array([[0, 1, 2], [0, 3, 1]])
    perm = np.array([2, 0, 3, 1])
    inv = np.argsort(perm)
    a = geometry.canonical_mesh(v, f)
    b = geometry.canonical_mesh(v[perm], inv[f][::-1])
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_background_planes_find_a_table():
    rng = np.random.default_rng(0)
    table = np.column_stack([rng.uniform(-0.5, 0.5, 5000), np.zeros(5000), rng.uniform(-0.5, 0.5, 5000)])
    blob = rng.normal([0, 0.1, 0], 0.02, (500, 3))
    planes = geometry.background_planes(np.vstack([table, blob]))
    assert abs(abs(planes[0][0][1]) - 1) < 1e-3
    keep = geometry.off_planes(np.vstack([table, blob]), planes)
    assert keep[:5000].mean() < 0.01 and keep[5000:].mean() > 0.9


# -- stage 4: states -------------------------------------------------------------------------------
def test_distance_matrix_and_segmentation():
    rng = np.random.default_rng(1)
    a = rng.uniform(0, 0.05, (300, 3))
    b = a + [0.0, 0.0, 0.02] * (a[:, :1] > 0.025)
    sig = np.r_[np.zeros(20), np.linspace(0, 1, 8), np.ones(20), np.linspace(1, 0, 8), np.zeros(20)]
    scans = [a + (b - a) * s for s in sig]
    D = states.distance_matrix(scans)
    assert D.shape == (len(sig), len(sig)) and np.allclose(D, D.T)
    assert D[0, 30] > 5 * D[0, 10]
    std = states.column_std(D)
    assert std[10] > std[24]          # stable frames have the higher std (paper Fig. 4b)
    seg = states.segment(sig, {"in": 0.0, "out": 1.0}, D, np.arange(len(sig)), 30.0)
    tr = seg["transitions"]
    assert [(t["from"], t["to"]) for t in tr] == [("in", "out"), ("out", "in")]
    assert abs(tr[0]["midpoint"] - 23.5) < 1.0 and abs(tr[1]["midpoint"] - 51.5) < 1.0


# -- stage 5: intervals ----------------------------------------------------------------------------
def test_pca_intervals_around_a_transition():
    t = np.arange(90)
    ang = np.zeros((90, 20))
    ang[:, 6] = np.clip((t - 30) / 10, 0, 1)          # one finger flexes over frames 30..40
    ang += np.random.default_rng(0).normal(0, 1e-4, ang.shape)
    proj, comps, mu, var = intervals.pca(ang)
    assert var[0] > 0.95
    hs = intervals.hand_intervals(proj[:, 0], [45.0], 30.0)[0]
    assert len(hs) == 1
    assert abs(hs[0]["start"] * 30 + 15) <= 3 and abs(hs[0]["end"] * 30 + 5) <= 3


# -- whole pipeline, report, evaluation, no peeking ------------------------------------------------
def test_train_writes_a_package_and_report(trained, capsys):
    out, rep = trained
    pkg = package.load(out)
    assert pkg.object_id == "camera"
    assert [s["name"] for s in pkg.states] == ["lens_in", "lens_out"]
    assert [(t["from"], t["to"]) for t in pkg.transitions] == [("lens_in", "lens_out")]
    assert pkg.arrays["prior/lens_in/angles"].shape[1] == 20
    assert pkg.arrays["prior/lens_in/wrist"].shape[1:] == (4, 4)
    assert pkg.arrays["demonstrator/rest_translations"].shape == (26, 3)
    assert set(pkg.meshes) == {"lens_in", "lens_out"}
    for f in ("distance_matrix.png", "pca_projection.png", "report.json"):
        assert (rep / f).is_file()
    data = json.loads((rep / "report.json").read_text())
    assert {"stages", "states", "intervals", "skin"} <= set(data)
    assert main(["inspect", str(out)]) == 0
    assert "hand interval" in capsys.readouterr().out


def test_evaluate_training(trained, camera_capture, capsys):
    out, _ = trained
    assert main(["evaluate-training", str(camera_capture), str(out), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["tracking_mean_mm"] < 10 and r["tracking_max_frame_mm"] < 30
    assert r["transitions_found"] == r["transitions_truth"] == 1 and r["transitions_spurious"] == 0
    assert r["midpoint_error_frames_max"] <= 2
    assert r["object_translation_mean_mm"] < 6


def test_no_peeking(trained, camera_capture, tmp_path):
    out, _ = trained
    cap = _copy(camera_capture, tmp_path / "camera")
    shutil.rmtree(cap / "groundtruth")
    out2 = tmp_path / "camera.hopkg"
    assert main(["-q", "train", str(cap), "-o", str(out2)]) == 0
    assert out2.read_bytes() == out.read_bytes()


def test_tracking_in_one_process_without_the_frame_cache_gives_the_same_package(trained, camera_capture,
                                                                                   tmp_path, monkeypatch):
    """Hand tracking runs in a forked process ahead of the object registration, on frames the
    capture check decoded once: the same package, byte for byte, as tracking on a thread of the
    one process with every frame read from disk when it is needed."""
    out, _ = trained
    monkeypatch.setenv("HOCONV_TRAIN_THREADS", "1")
    monkeypatch.setenv("HOCONV_FRAME_CACHE_MB", "0")
    assert not capmod.open_capture(camera_capture).cache
    out2 = tmp_path / "camera.hopkg"
    assert main(["-q", "train", str(camera_capture), "-o", str(out2)]) == 0
    assert out2.read_bytes() == out.read_bytes()


@pytest.mark.parametrize("threads", ["0", "1"])
def test_an_error_in_hand_tracking_reaches_the_user(small, tmp_path, capsys, monkeypatch, threads):
    """An error raised while tracking the hand (in the worker process or thread) is the command's
    error: one line, exit 2, no package."""
    from hoconv.errors import InputError
    from hoconv_plugins.capture_ingest import tracking

    def broken(self, *a, **k):
        raise InputError("depth frame has no finite values", small / "depth" / "000003.png")
    monkeypatch.setattr(tracking.Tracker, "step", broken)
    monkeypatch.setenv("HOCONV_TRAIN_THREADS", threads)
    err = _err(capsys, ["train", str(small), "-o", str(tmp_path / "x.hopkg")])
    assert "000003.png" in err and "no finite values" in err
    assert not (tmp_path / "x.hopkg").exists()


def test_bundled_package_rebuilds(tmp_path):
    import importlib.util
    spec = importlib.util.spec_from_file_location("build_packages", Path(__file__).resolve().parents[1] /
                                                  "examples" / "build_packages.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    bundled = Path(__file__).resolve().parents[1] / "examples" / "packages" / "pestle.hopkg"
    assert bundled.is_file()
    rebuilt = tmp_path / "pestle.hopkg"
    rebuilt.write_bytes(mod.build("pestle", tmp_path))
    # the same package: every state, transition and offset, every array to float precision (the
    # last bits follow the numpy / LAPACK build, so bytes are compared only on one machine:
    # test_no_peeking)
    a, b = package.load(bundled), package.load(rebuilt)
    assert values_close(a.meta, b.meta, 1e-9), "the rebuilt package's description differs from the bundled one"
    assert sorted(a.arrays) == sorted(b.arrays)
    for k in a.arrays:
        assert a.arrays[k].shape == b.arrays[k].shape, k
        np.testing.assert_allclose(b.arrays[k], a.arrays[k], rtol=0, atol=1e-6, err_msg=k)


# -- bad input -------------------------------------------------------------------------------------
@pytest.fixture
def small(camera_capture, tmp_path) -> Path:
    """A 12-frame copy of the camera capture (checks happen before any tracking)."""
    d = tmp_path / "small"
    shutil.copytree(camera_capture, d, ignore=shutil.ignore_patterns("0000[2-9]*.png", "00001[2-9].png"))
    meta = json.loads((d / "capture.json").read_text())
    meta["frames"] = 12
    meta["timestamps"] = meta["timestamps"][:12]
    (d / "capture.json").write_text(json.dumps(meta))
    labels = json.loads((d / "labels.json").read_text())
    labels["frames"] = [f for f in labels["frames"] if f["frame"] < 12]
    (d / "labels.json").write_text(json.dumps(labels))
    return d


def _err(capsys, argv) -> str:
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("hoconv: ")
    return err


def test_no_labels(small, tmp_path, capsys):
    (small / "labels.json").unlink()
    assert "labels.json" in _err(capsys, ["train", str(small), "-o", str(tmp_path / "x.hopkg")])
    assert not (tmp_path / "x.hopkg").exists()


@pytest.mark.parametrize("err", [-0.002, 0, 0.5, True, "2mm"])
def test_an_impossible_labeller_error_is_refused(small, tmp_path, capsys, err):
    labels = json.loads((small / "labels.json").read_text())
    labels["labeller_error_m"] = err
    (small / "labels.json").write_text(json.dumps(labels))
    msg = _err(capsys, ["train", str(small), "-o", str(tmp_path / "x.hopkg")])
    assert "labeller_error_m" in msg and "labels.json" in msg
    assert not (tmp_path / "x.hopkg").exists()


def test_missing_and_mismatched_frames(small, tmp_path, capsys):
    (small / "depth" / "000004.png").unlink()
    (small / "depth" / "000005.png").unlink()
    assert "consecutive bad frames" in _err(capsys, ["train", str(small), "-o", str(tmp_path / "x.hopkg")])
    Image.new("RGB", (320, 240)).save(small / "color" / "000000.png")
    assert "frame 0" in _err(capsys, ["train", str(small), "-o", str(tmp_path / "x.hopkg")])


def test_corrupt_png_isolated_is_skipped(small):
    (small / "color" / "000006.png").write_bytes(b"\x89PNG\r\n\x1a\nbroken")
    with pytest.warns(capmod.CaptureWarning, match="skipping frame 6"):
        cap = capmod.open_capture(small)
    assert 6 not in cap.frames and cap.skipped == [6]


def test_many_corrupt_frames_fail(small, tmp_path, capsys):
    for i in (2, 4, 8):
        (small / "depth" / f"{i:06d}.png").write_bytes(b"not a png")
    assert "bad" in _err(capsys, ["train", str(small), "-o", str(tmp_path / "x.hopkg")])


def test_frame_count_mismatch(small, tmp_path, capsys):
    meta = json.loads((small / "capture.json").read_text())
    meta["frames"] = 40
    (small / "capture.json").write_text(json.dumps(meta))
    assert "bad frames" in _err(capsys, ["train", str(small), "-o", str(tmp_path / "x.hopkg")])


def test_hand_never_appears(small, tmp_path, capsys):
    lab = json.loads((small / "labels.json").read_text())
    for f in lab["frames"]:
        f["joints_camera"] = (np.asarray(f["joints_camera"]) + [0.25, 0.15, 0.0]).tolist()
        f.pop("joints_pixel", None)
    (small / "labels.json").write_text(json.dumps(lab))
    assert "hand" in _err(capsys, ["train", str(small), "-o", str(tmp_path / "x.hopkg")])


def test_not_a_capture(tmp_path, capsys):
    assert "capture" in _err(capsys, ["train", str(tmp_path), "-o", str(tmp_path / "x.hopkg")])
