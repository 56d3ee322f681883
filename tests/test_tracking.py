"""Hand tracking (issue 4) on synthetic depth rendered from the tracking hand model itself: chained
finger samples, following a curling finger, re-acquiring the hand after a jump, the labelled key
poses' interpolated prior. Fast: no simulation, a 200 x 160 depth image splatted from the model."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hoconv.hand import JOINT_INDEX
from hoconv_plugins.capture_ingest.capture import Capture
from hoconv_plugins.capture_ingest.handmodel import SEG_PARENT, SEGMENTS, HandModel
from hoconv_plugins.capture_ingest.tracking import Tracker, _decompose, predict

W, H, FAR = 200, 160, 0.8
INDEX = [4, 6, 7]          # index proximal flexion, intermediate, distal


@pytest.fixture(scope="module")
def hm() -> HandModel:
    from hoconv_plugins.structured_light.demonstrator import demonstrator
    return HandModel(demonstrator().description())


@pytest.fixture(scope="module")
def cap() -> Capture:
    K = np.array([[260.0, 0, W / 2], [0, 260.0, H / 2], [0, 0, 1]])
    return Capture(Path("."), {}, W, H, K, np.eye(4), 30.0, 1, [0], {})


def _sphere(n):
    i = np.arange(n) + 0.5
    phi, th = np.arccos(1 - 2 * i / n), np.pi * (1 + 5 ** 0.5) * i
    return np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], 1)


def render(hm, cap, x):
    """(depth (H, W), hand mask) of the model's capsules + palm spheres in front of a far wall."""
    world = hm.fk(x).world
    S = _sphere(300)
    pts = []
    for ci in range(len(hm.cap_joint)):
        J = world[hm.cap_joint[ci]]
        L, r = hm.cap_len[ci], hm.cap_rad[ci]
        Z, A = np.meshgrid(np.linspace(0, -L, max(2, int(L / 0.001))), np.linspace(0, 2 * np.pi, 40, endpoint=False),
                           indexing="ij")
        p = np.vstack([np.stack([r * np.cos(A), r * np.sin(A), Z], -1).reshape(-1, 3), S * r, S * r + [0, 0, -L]])
        pts.append(p @ J[:3, :3].T + J[:3, 3])
    Wm = world[JOINT_INDEX["wrist"]]
    pc = hm.palm_centres @ Wm[:3, :3].T + Wm[:3, 3]
    pts.append((pc[:, None] + S[None] * hm.palm_h).reshape(-1, 3))
    uvz = cap.project(np.vstack(pts))
    u, v = np.rint(uvz[:, 0]).astype(int), np.rint(uvz[:, 1]).astype(int)
    ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    z = np.full(H * W, FAR)
    np.minimum.at(z, v[ok] * W + u[ok], uvz[ok, 2])
    z = z.reshape(H, W).astype(np.float32)
    return z, z < FAR


def start_pose(hm, palm_to_camera=True):
    x = np.zeros(26)
    x[:3] = [0.0, 0.05, 0.45]
    R = Rotation.from_euler("x", -90, degrees=True)
    if palm_to_camera:
        R = Rotation.from_euler("y", 180, degrees=True) * R
    x[3:6] = R.as_rotvec()
    x[6:] = np.clip(0.1, hm.lo, hm.hi)
    return x


def _err_mm(hm, a, b):
    return float(np.linalg.norm(hm.joints(a) - hm.joints(b), axis=1).mean() * 1000)


def _start(hm, cap, x):
    tr = Tracker(hm, cap)
    tr.anchor = x[6:].copy()
    dep, m = render(hm, cap, x)
    tr.observe(m, dep, x)
    return tr


def test_chain_samples_hang_on_their_parent_and_spread_flexion(hm, cap):
    x = start_pose(hm)
    tr = Tracker(hm, cap)
    Tpred = tr._segment_world(x)
    smp = tr._chain_samples(Tpred)
    assert len(smp) == len(SEGMENTS) and all(len(s) == tr.S for s in smp)
    assert all(np.allclose(smp[s][0], Tpred[s]) for s in range(len(SEGMENTS)))   # sample 0: the prediction
    for s in range(1, len(SEGMENTS)):
        p = SEG_PARENT[s]
        parent = smp[p] if p else np.repeat(Tpred[0][None], tr.S, 0)
        E = parent @ tr.offsets[s]
        # every sample's joint sits exactly at the end of the same-index parent sample: zero
        # connection cost along a chain, so a whole finger can curl in one frame
        assert np.abs(E[:, :3, 3] - smp[s][:, :3, 3]).max() < 1e-9
        rel = np.einsum("sji,sjk->sik", E[:, :3, :3], smp[s][:, :3, :3])
        f, a, t = _decompose(rel)
        f0 = _decompose((np.linalg.inv(Tpred[p] @ tr.offsets[s]) @ Tpred[s])[None, :3, :3])[0][0]
        assert 0.1 < np.std(f - f0) < 0.5           # mostly flexion ...
        assert np.abs(t).max() < 0.15               # ... hardly any twist
    # the chained proposals reach a curled finger far beyond the independent proposals' reach
    distal = SEGMENTS.index("index_distal")
    chained = np.linalg.norm(smp[distal][:, :3, 3] - Tpred[distal][:3, 3], axis=1).max()
    alone = np.linalg.norm(tr._samples(Tpred[distal], distal)[:, :3, 3] - Tpred[distal][:3, 3], axis=1).max()
    assert chained > 0.01 and chained > 2 * alone


def test_tracker_follows_a_curling_finger(hm, cap):
    x = start_pose(hm)
    tr = _start(hm, cap, x)
    xs = [x.copy()]
    for f in range(1, 11):                      # index curls 1.2 rad at its two inner joints in 10 frames
        xt = x.copy()
        xt[6 + 4] += 0.12 * f
        xt[6 + 6] += 0.12 * f
        xt[6 + 7] += 0.06 * f
        dep, m = render(hm, cap, xt)
        xe, _ = tr.step(predict(xs[-2:]), xs[-1], m, dep)
        xs.append(xe)
    assert np.abs(xe[6:][INDEX] - xt[6:][INDEX]).max() < 0.35
    assert _err_mm(hm, xe, xt) < 3.0


def test_tracker_reacquires_the_hand_after_a_jump(hm, cap):
    x = start_pose(hm)
    errs = {}
    for jump in (0.02, np.inf):                 # with and without the centroid re-acquisition
        tr = _start(hm, cap, x)
        tr.jump = jump
        xs = [x.copy()]
        for f in range(1, 5):
            xt = x.copy()
            xt[1] += 0.002 * f
            if f >= 3:                          # the hand jumps 5 cm between frames 2 and 3
                xt[:3] += [0.0, -0.045, 0.02]
            dep, m = render(hm, cap, xt)
            xe, _ = tr.step(predict(xs[-2:]), xs[-1], m, dep)
            xs.append(xe)
        errs[jump] = _err_mm(hm, xe, xt)
        if jump == 0.02:
            assert tr.stats["reacquired"] >= 1
    assert errs[0.02] < 3.0
    assert errs[np.inf] > 10.0


def test_fit_score_prefers_the_true_pose(hm, cap):
    from scipy.spatial import cKDTree
    x = start_pose(hm)
    dep, m = render(hm, cap, x)
    tr = Tracker(hm, cap)
    tree = cKDTree(cap.backproject(dep, m)[0])
    moved = x.copy()
    moved[:3] += [0.0, 0.03, 0.0]
    assert tr.fit_score(x, dep, tree) < 0.5 < tr.fit_score(moved, dep, tree)


def test_key_pose_prior_interpolates_between_labels(hm, cap):
    tr = Tracker(hm, cap)
    tr.anchor = np.zeros(20)
    assert np.array_equal(tr.anchor_at(5), np.zeros(20))          # no key poses: the fixed anchor
    a, b = np.full(20, 0.2), np.full(20, 1.0)
    tr.set_key_poses([40, 0], [b, a])                                 # any order
    assert np.allclose(tr.anchor_at(10), 0.4)
    assert np.allclose(tr.anchor_at(0), 0.2) and np.allclose(tr.anchor_at(40), 1.0)
    assert np.allclose(tr.anchor_at(99), 1.0)                        # after the last label: its value



def test_at_frame_sets_the_interpolated_prior(hm, cap):
    tr = Tracker(hm, cap)
    tr.anchor = np.zeros(20)
    tr.at_frame(3)                                           # no key poses: unchanged
    assert np.array_equal(tr.anchor, np.zeros(20))
    tr.set_key_poses([0, 20], [np.full(20, 0.1), np.full(20, 0.9)])
    tr.at_frame(10)
    assert np.allclose(tr.anchor, 0.5)


def test_tracker_keeps_up_with_a_fast_flick(hm, cap):
    # the index finger flexes 1.05 rad at its two inner joints in 3 frames (0.35 rad a frame, as a
    # thumb flicking a phone open moves): the track keeps within 0.25 rad of it during the flick
    # and within 0.2 rad a frame later (with a 0.12 rad temporal prior it lagged 0.37 and 0.25)
    x = start_pose(hm)
    tr = _start(hm, cap, x)
    xs = [x.copy(), x.copy()]
    for f in range(1, 6):
        xt = x.copy()
        xt[6 + 4] += 0.35 * min(f, 3)
        xt[6 + 6] += 0.35 * min(f, 3)
        dep, m = render(hm, cap, xt)
        xe, _ = tr.step(predict(xs[-2:]), xs[-1], m, dep)
        xs.append(xe)
        err = np.abs(xe[6:][[4, 6]] - xt[6:][[4, 6]]).max()
        assert err < (0.25 if f <= 3 else 0.2), (f, err)
    assert _err_mm(hm, xe, xt) < 3.0


def test_labels_are_a_soft_observation_next_to_the_depth_data(hm, cap):
    # a labelled frame: labels with a labeller's 2 mm per coordinate, the track so far a little off
    x = start_pose(hm)
    x[6:] = np.clip(x[6:] + np.random.default_rng(3).uniform(0.1, 0.5, 20), hm.lo, hm.hi)
    labels = hm.joints(x) + np.random.default_rng(4).normal(0, 0.002, (26, 3))
    fit = hm.fit_joints(labels)
    prior = x.copy()
    prior[6:] = np.clip(x[6:] + 0.1, hm.lo, hm.hi)
    tr = Tracker(hm, cap)
    dep, m = render(hm, cap, x)
    obs = tr.observe(m, dep, fit)
    fused = tr.refine(fit, prior, obs, labels=labels)
    ang = lambda y: float(np.abs(y[6:] - x[6:]).max())  # noqa: E731
    # the fit alone carries the labeller's noise into the angles; with the depth data it carries less
    assert _err_mm(hm, fused, x) < _err_mm(hm, fit, x)
    assert ang(fused) < ang(fit)
    # no depth points at all: the labels alone pull a pose 0.3 rad off onto them
    empty = tr.observe(np.zeros_like(m), dep, fit)
    assert empty.tree is None
    off = x.copy()
    off[6:] = np.clip(x[6:] - 0.3, hm.lo, hm.hi)
    y = tr.refine(off, off, empty, labels=labels)
    assert float(np.linalg.norm(hm.joints(y) - labels, axis=1).mean()) < 0.004
