"""Synthesis passes on tiny arrays (issue 5): equations (2) and (3), the object track, retargeting,
key poses, pass registration."""
from __future__ import annotations

import numpy as np
import pytest

from hoconv import plugin
from hoconv.hand import JOINT_INDEX
from hoconv_plugins.synthesis import geometry as geo
from hoconv_plugins.synthesis.blend import blend, eq3
from hoconv_plugins.synthesis.interpolate import eq2, interpolate
from hoconv_plugins.synthesis.state import Key, Segment, SynthState
from hoconv_plugins.synthesis.track import articulation_value, find_transitions, motion_states

from synthesis_fixtures import PACKAGE, tiny_phone  # noqa: F401


# --- equation (2) ----------------------------------------------------------------------------------
def test_eq2_exact_values():
    out = eq2([0.0, 1.0], [4.0, 3.0], [0.0, 0.25, 0.5, 1.0])
    np.testing.assert_allclose(out, [[0, 1], [2, 2], [4 * np.sqrt(0.5), 1 + 2 * np.sqrt(0.5)], [4, 3]])
    # slows down towards the target: equal time steps give shrinking increments
    steps = np.diff(eq2([0.0], [1.0], np.linspace(0, 1, 11))[:, 0])
    assert np.all(np.diff(steps) < 0)


def _state(times, keys=(), segments=(), poses=None):
    class Track:
        pass
    tr = Track()
    tr.times = np.asarray(times, float)
    return SynthState(track=tr, package=None, rig=None, demonstrator=None, hand=None, ref=np.eye(3), options={},
                      keys=tuple(keys), segments=tuple(segments), poses=poses)


def test_interpolate_pass_eq2_between_contacts_and_freeze_in_pauses():
    p0, p1, p2 = np.zeros(26), np.full(26, 1.0), np.full(26, 3.0)
    keys = [Key(0.0, "contact", p0), Key(1.0, "contact", p1), Key(2.0, "transition_end", p1),
            Key(3.0, "transition_start", p2)]
    st = interpolate()(_state([0.0, 0.25, 1.0, 1.5, 2.5, 3.0, 4.0], keys))
    np.testing.assert_allclose(st.poses[:, 0], [0.0, 0.5, 1.0, 1.0 + 0.0, 1.0, 3.0, 3.0])
    # 1.5 lies between a contact (1.0) and a transition end (2.0) with equal poses: eq. 2 = freeze
    # 2.5 lies in a pause between a transition end and the next start: freeze at the end's pose


def test_a_frozen_pause_eases_into_a_different_next_key():
    p1, p2 = np.full(26, 1.0), np.full(26, 3.0)
    keys = [Key(2.0, "transition_end", p1), Key(3.0, "transition_start", p2)]
    times = [2.0, 2.5, 2.6, 2.8, 2.9, 3.0]
    st = interpolate()(_state(times, keys))  # eased over the pause's last 0.4 s, sin^2
    np.testing.assert_allclose(st.poses[:, 0], [1.0, 1.0, 1.0, 2.0, 1.0 + 2.0 * np.sin(0.375 * np.pi) ** 2, 3.0])
    st = interpolate(ease=0.0)(_state(times, keys))  # held to the key
    np.testing.assert_allclose(st.poses[:, 0], [1.0, 1.0, 1.0, 1.0, 1.0, 3.0])


# --- equation (3) ----------------------------------------------------------------------------------
def test_eq3_closed_form_matches_a_direct_linear_solve():
    rng = np.random.default_rng(3)
    n, D, alpha = 7, 3, 10.0
    d_tilde = rng.normal(size=(n, D))
    th0, th1 = rng.normal(size=D), rng.normal(size=D)
    closed = eq3(th0, d_tilde, th1, alpha)
    for k in range(D):  # argmin |x - d|^2 + alpha |th0 + 1.x - th1|^2 as one least-squares system
        A = np.vstack([np.eye(n), np.sqrt(alpha) * np.ones((1, n))])
        b = np.r_[d_tilde[:, k], np.sqrt(alpha) * (th1[k] - th0[k])]
        direct = np.linalg.lstsq(A, b, rcond=None)[0]
        np.testing.assert_allclose(closed[:, k], direct, atol=1e-12)
    # alpha = 0: the replay itself; alpha -> inf: lands exactly on theta1
    np.testing.assert_allclose(eq3(th0, d_tilde, th1, 0.0), d_tilde)
    np.testing.assert_allclose(th0 + eq3(th0, d_tilde, th1, 1e12).sum(0), th1, atol=1e-9)


def test_blend_pass_replays_the_transition_and_blends_to_the_next():
    times = np.linspace(0.0, 1.0, 11)
    replay = np.zeros((11, 26))
    replay[:, 6] = np.sin(times)
    theta1 = np.zeros(26)
    theta1[6] = 2.0
    seg = Segment(0.0, 1.0, times, replay, theta1)
    st = blend(alpha=10.0)(_state(times, segments=[seg], poses=np.zeros((11, 26))))
    inc = np.diff(st.poses[:, 6])
    expect = eq3(replay[0, 6:7], np.diff(replay[:, 6:7], axis=0), theta1[6:7], 10.0)[:, 0]
    np.testing.assert_allclose(inc, expect, atol=1e-12)
    gap = replay[-1, 6] - theta1[6]
    assert abs(st.poses[-1, 6] - theta1[6]) == pytest.approx(abs(gap) / (1 + 10 * 10))


def test_a_contact_inside_a_replay_is_met_fingers_released_quickly_wrist_over_the_segment():
    from hoconv_plugins.synthesis.blend import window
    times = np.linspace(0.0, 1.0, 11)
    replay = np.zeros((11, 26))
    seg = Segment(0.0, 1.0, times, replay, np.zeros(26))
    key = np.zeros(26)
    key[0], key[6] = 0.02, 0.5          # wrist x 2 cm, first finger angle 0.5 rad
    st = blend(alpha=10.0, release=0.3, clear=False)(
        _state(times, keys=[Key(0.0, "contact", key)], segments=[seg], poses=np.zeros((11, 26))))
    # the segment starts at the contact (a replay cut there): its pose exactly
    np.testing.assert_allclose(st.poses[0], key, atol=1e-15)
    # the wrist's correction fades (raised cosine) to the segment's end, the finger's by 0.3 s
    np.testing.assert_allclose(st.poses[:, 0], 0.02 * (0.5 + 0.5 * np.cos(np.pi * times)), atol=1e-15)
    np.testing.assert_allclose(st.poses[:, 6], 0.5 * window(times, 0.0, 0.0, 0.3), atol=1e-15)
    assert np.all(st.poses[3:, 6] == 0.0) and st.poses[2, 6] > 0.0
    np.testing.assert_allclose(window(np.array([0.0, 0.5, 1.0, 1.5, 2.0, 2.5]), 0.0, 1.0, 2.0),
                               [0.0, 0.5, 1.0, 0.5, 0.0, 0.0], atol=1e-15)
    from hoconv.errors import UsageError
    for bad in (-0.5, float("nan")):
        with pytest.raises(UsageError, match="release"):
            blend(release=bad)


def test_a_replay_is_cut_at_the_contacts_before_and_after_the_object_transition():
    from hoconv_plugins.synthesis.keyposes import cut_at_contacts
    placed = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    poses = np.repeat((10.0 * placed)[:, None], 26, axis=1)
    # the object moves over 1.8 .. 2.6 s
    t, p = cut_at_contacts(placed, poses, 1.8, 2.6, [0.25, 0.5, 3.5, 3.75, 9.0])
    np.testing.assert_allclose(t, [0.5, 1.0, 2.0, 3.0, 3.5])
    np.testing.assert_allclose(p[:, 0], [5.0, 10.0, 20.0, 30.0, 35.0])
    # contacts outside it, on its ends, or while the object moves: the replay as placed
    for cts in ([], [-1.0, 5.0], [0.0, 4.0], [1.9, 2.5]):
        t, p = cut_at_contacts(placed, poses, 1.8, 2.6, cts)
        np.testing.assert_array_equal(t, placed)
        np.testing.assert_array_equal(p, poses)


# --- object track ------------------------------------------------------------------------------------
def test_articulation_values_revolute_and_prismatic():
    from hoconv import so3
    ang = np.array([0.0, 0.5, -1.0, 2.5])
    m = so3.compose(np.zeros((4, 3)), so3.from_axis_angle([-1.0, 0, 0], ang))
    np.testing.assert_allclose(articulation_value(m, "revolute", [-1, 0, 0]), ang, atol=1e-12)
    np.testing.assert_allclose(articulation_value(m, "revolute", [1, 0, 0]), -ang, atol=1e-12)
    t = np.zeros((3, 4, 4))
    t[:] = np.eye(4)
    t[:, 2, 3] = [0.0, 0.01, 0.018]
    np.testing.assert_allclose(articulation_value(t, "prismatic", [0, 0, 1]), [0, 0.01, 0.018])


def test_motion_states_and_transition_midpoints():
    times = np.arange(0, 60) / 30.0
    pose = np.repeat(np.eye(4)[None], 60, 0)
    pose[20:40, 1, 3] = np.linspace(0, 0.2, 20)  # lifted, then held in the air
    pose[40:, 1, 3] = 0.2
    mv = motion_states(times, pose)
    assert mv[:20].sum() == 0 and mv[21:].all()  # held in the air stays "moving"
    tr = find_transitions(times, mv, ("still", "moving"))
    assert [(t.src, t.dst) for t in tr] == [("still", "moving")]
    assert tr[0].midpoint == pytest.approx((times[20] + times[21]) / 2)
    # articulation transition: midpoint where the value crosses halfway between the ranges
    states = [{"name": "a", "ranges": {"x": [0, 0.1]}}, {"name": "b", "ranges": {"x": [0.9, 1.0]}}]
    values = {"x": np.clip((times - 0.5), 0, 1)}
    from hoconv_plugins.synthesis.track import articulation_states
    st = articulation_states(values, states)
    (t,) = find_transitions(times, st, ("a", "b"), values, states)
    assert t.midpoint == pytest.approx(1.0, abs=1e-9)


def test_track_of_the_tiny_phone(tmp_path):
    from hoconv import package, read
    from hoconv_plugins.synthesis.track import object_track
    src = tiny_phone(tmp_path / "p.glb", interpolation="CUBICSPLINE")
    pkg = package.load(PACKAGE)
    tr = object_track(read(src), pkg)
    assert tr.node == "phone" and tr.object_id == "phone"
    assert tr.articulations["hinge"][0] == pytest.approx(0.0, abs=1e-6)
    assert tr.articulations["hinge"][-1] == pytest.approx(2.72, abs=1e-5)
    assert [(t.src, t.dst) for t in tr.transitions] == [("closed", "open")]
    assert 0.3 < tr.transitions[0].midpoint < 1.1
    assert len(tr.contacts) == 1 and tr.contacts[0].finger == "thumb"
    assert tr.times[tr.contacts[0].frame] == pytest.approx(tr.contacts[0].time)


def test_a_contact_a_hair_off_a_frame_is_at_that_frame(tmp_path):
    """Contact times written with 6 decimals (1.366667 s, 3e-7 s off the frame at 41/30 s) become
    that frame: two frame times that close would be one at the output's float32 precision."""
    from hoconv import package, read
    from hoconv_plugins.synthesis.track import object_track
    src = tiny_phone(tmp_path / "p.glb", contacts=[{"time": 1.366667, "finger": "thumb", "target": "key_5"},
                                                   {"time": 1.61, "finger": "thumb", "target": "key_5"}])
    tr = object_track(read(src), package.load(PACKAGE))
    assert np.all(np.diff(tr.times.astype(np.float32)) > 0)
    assert tr.contacts[0].time == tr.times[tr.contacts[0].frame] == pytest.approx(41 / 30, abs=1e-9)
    assert tr.contacts[1].time == tr.times[tr.contacts[1].frame] == 1.61   # 3.3 ms off: a frame of its own
    off_grid = np.abs(tr.times * 30.0 - np.round(tr.times * 30.0)) > 1e-6
    np.testing.assert_array_equal(tr.times[off_grid], [1.61])


# --- retarget, key poses ---------------------------------------------------------------------------
def test_retarget_keeps_fingertips_and_is_identity_on_the_same_anatomy():
    from hoconv import load_rig, package
    from hoconv_plugins.synthesis.retarget import retarget_poses
    pkg = package.load(PACKAGE)
    demo = geo.demonstrator_rig(pkg)
    ang = pkg.arrays["prior/open/angles"][:5]
    poses = geo.make_pose(pkg.arrays["prior/open/wrist"][:5], ang, np.eye(3))
    same = retarget_poses(poses, demo, demo, np.eye(3))
    np.testing.assert_allclose(geo.joint_world(demo, same, np.eye(3))[..., :3, 3],
                               geo.joint_world(demo, poses, np.eye(3))[..., :3, 3], atol=2e-4)
    rig = load_rig("adult_right")
    out = retarget_poses(poses, demo, rig, np.eye(3))
    tips_d = geo.joint_world(demo, poses, np.eye(3))[:, geo.TIP_INDEX][..., :3, 3]
    tips_r = geo.joint_world(rig, out, np.eye(3))[:, geo.TIP_INDEX][..., :3, 3]
    gap = np.linalg.norm(tips_d - tips_r, axis=-1)
    assert np.median(gap[:, 1:]) < 0.004  # the four fingers keep their tips (within the rig's limits)


def test_contact_key_pose_reaches_the_target_without_entering_a_box():
    from hoconv import load_rig
    import trimesh
    rig = load_rig("adult_right")
    box = trimesh.creation.box(extents=(0.2, 0.02, 0.2))
    box.apply_translation((0, -0.06, -0.1))
    sdf = geo.ObjectSDF([("box", np.asarray(box.vertices), np.asarray(box.faces))])
    x0 = np.zeros(26)
    target = np.array([0.0, -0.05, -0.16])
    tip = JOINT_INDEX["index_tip"]
    x, info = geo.solve_pose(rig, x0, np.eye(3), tips={tip: target}, sdf=sdf, part_tf=np.eye(4)[None],
                             surface=geo.HandSurface(rig), exclude_from_pen=(tip,), iters=30)
    assert info["tip_error"] < 0.001
    assert info["penetration"] < 0.002


def test_skipping_far_points_gives_the_same_solve(monkeypatch):
    # solve_pose queries only the points a lower bound allows inside the clearance; with every
    # point queried the solves (a press onto a box, a hand pushed out of a sphere) are the same
    import trimesh
    from hoconv import load_rig
    rig = load_rig("adult_right")
    box = trimesh.creation.box(extents=(0.2, 0.02, 0.2))
    box.apply_translation((0, -0.06, -0.1))
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    ball.apply_translation((0.0, -0.01, -0.09))
    tip = JOINT_INDEX["index_tip"]
    cases = [(box, dict(tips={tip: np.array([0.0, -0.05, -0.16])}, exclude_from_pen=(tip,), iters=30)),
             (ball, dict(iters=15))]
    for mesh, kw in cases:
        sdf = geo.ObjectSDF([("part", np.asarray(mesh.vertices), np.asarray(mesh.faces))])
        out = []
        for skip in (True, False):
            monkeypatch.setattr(geo, "SKIP_FAR", skip)
            out.append(geo.solve_pose(rig, np.zeros(26), np.eye(3), sdf=sdf, part_tf=np.eye(4)[None],
                                      surface=geo.HandSurface(rig), **kw))
        assert np.array_equal(out[0][0], out[1][0]) and out[0][1] == out[1][1]
        assert np.abs(out[0][0]).max() > 1e-3          # (the solve moved the hand)


@pytest.mark.parametrize("which", ["adult_right", "small_left", "demonstrator", "three_dofs"])
def test_point_jacobian_matches_central_differences(which):
    # the pose solver's exact Jacobian: skinned vertices (or bone points of the skeleton-only
    # demonstrator) and fingertip joints, against central differences of the forward
    # kinematics, at a random pose inside the limits with an arbitrary reference rotation; and a
    # rig with three DOFs on one joint (the little finger's abduction moved to the index's
    # proximal joint as a twist: the general path, DOFs applied one after another)
    import dataclasses

    from hoconv.package import load
    from hoconv.rig import load_rig

    rig = geo.demonstrator_rig(load(PACKAGE)) if which == "demonstrator" else \
        load_rig("adult_right" if which == "three_dofs" else which)
    if which == "three_dofs":
        k = next(i for i, d in enumerate(rig.dofs) if d.joint == "little_proximal" and d.kind == "abduct")
        dofs = list(rig.dofs)
        dofs[k] = dataclasses.replace(dofs[k], joint="index_proximal", axis=(0.0, 0.0, 1.0))
        rig = dataclasses.replace(rig, dofs=tuple(dofs))
        assert not geo._kin(rig).simple
    rng = np.random.default_rng(3)
    lo, hi = geo.dof_bounds(rig)
    x = np.concatenate([rng.normal(0, 0.05, 3), rng.normal(0, 1, 3), rng.uniform(lo[6:], hi[6:])])
    ref = geo.rotvec_to_matrix(rng.normal(0, 1, 3))
    surf = geo.HandSurface(rig)
    sel = np.arange(0, len(surf.radius), 5)
    jw = geo.joint_world(rig, x[None], ref)[0]
    X, W = surf.shares(jw, sel)
    assert np.allclose(X.sum(0).T, surf.points(jw[None], sel)[0], atol=1e-12)
    XX = np.repeat(x[None], 52, axis=0)
    XX[np.arange(26), np.arange(26)] += 1e-6
    XX[26 + np.arange(26), np.arange(26)] -= 1e-6
    jws = geo.joint_world(rig, XX, ref)
    P = surf.points(jws, sel)
    fd = np.swapaxes((P[:26] - P[26:]) / 2e-6, 1, 2)
    assert np.allclose(geo.point_jacobian(rig, x, ref, jw, X, W), fd, atol=1e-8)
    tips = np.array([JOINT_INDEX["thumb_tip"], JOINT_INDEX["index_tip"], JOINT_INDEX["little_tip"]])
    T = jws[:, tips][..., :3, 3]
    fd = np.swapaxes((T[:26] - T[26:]) / 2e-6, 1, 2)
    assert np.allclose(geo.point_jacobian(rig, x, ref, jw, *geo.joint_shares(jw, tips)), fd, atol=1e-8)


def test_closest_points_on_triangles_match_a_reference_in_every_region():
    import trimesh.triangles
    rng = np.random.default_rng(3)
    tri = rng.normal(size=(4000, 3, 3))
    p = rng.normal(size=(4000, 3)) * 2.0  # far and near: every vertex, edge and face region
    np.testing.assert_allclose(geo.closest_on_triangles(tri, p), trimesh.triangles.closest_point(tri, p),
                               rtol=0, atol=1e-12)
    one = np.repeat(np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]]), 4, axis=0)
    got = geo.closest_on_triangles(one, np.array([[0.0, 0, 1], [0.5, -1, 0], [2, 2, 0], [0.2, 0.2, 0.5]]))
    np.testing.assert_allclose(got, [[0, 0, 0], [0.5, 0, 0], [0.5, 0.5, 0], [0.2, 0.2, 0]], rtol=0, atol=1e-15)


def test_signed_distance_is_exact_and_one_lipschitz():
    """The distance the contact and clearing solves minimise moves no faster than the point (in
    float64: open3d's float32 closest point broke this by up to micrometres, which stalled the
    solver at different poses for the same animation from glTF and USD), with the sign of the side
    and its gradient pointing away from the surface."""
    import trimesh
    box = trimesh.creation.box(extents=(0.09, 0.008, 0.18))  # a phone half: large triangles
    sdf = geo.ObjectSDF([("body", np.asarray(box.vertices), np.asarray(box.faces))])
    rng = np.random.default_rng(0)
    P = rng.uniform(-1, 1, (2000, 3)) * [0.05, 0.006, 0.1]
    step = rng.normal(size=P.shape)
    step *= 1e-7 / np.linalg.norm(step, axis=1, keepdims=True)
    tf = np.eye(4)[None]
    d0, g0 = sdf.sd_grad(P, tf, margin=None)
    d1 = sdf.sd(P + step, tf)
    assert np.max(np.abs(d1 - d0)) <= 1e-7 + 1e-10
    half = np.array([0.045, 0.004, 0.09])
    inside = np.all(np.abs(P) < half, axis=1)
    np.testing.assert_array_equal(d0 < 0, inside)
    want = np.where(inside, -np.min(half - np.abs(P), axis=1), None)
    np.testing.assert_allclose(d0[inside], want[inside].astype(float), rtol=0, atol=1e-12)
    # the gradient: a unit vector along which the distance grows at rate 1
    np.testing.assert_allclose(np.linalg.norm(g0, axis=1), 1.0, atol=1e-9)
    d2 = sdf.sd(P + 1e-6 * g0, tf)
    np.testing.assert_allclose(d2 - d0, 1e-6, atol=1e-9)


# --- passes are plugins -------------------------------------------------------------------------------
def test_default_pass_order_and_a_registered_third_party_pass_runs_in_order():
    from hoconv import hookimpl
    from hoconv_plugins.synthesis.pipeline import pass_order, registered_passes

    assert pass_order() == ["keyposes", "retarget", "interpolate", "blend"]
    calls = []

    def tweak(**options):
        def tweak_pass(state):
            calls.append(("tweak", state.space))
            return state
        return tweak_pass
    tweak.name = "tweak"
    tweak.after = "retarget"

    class ThirdParty:
        @hookimpl
        def hoconv_register_passes(self):
            return [tweak]

    pm = plugin.make_plugin_manager()
    pm.register(ThirdParty(), name="thirdparty")
    with plugin.use(pm):
        assert pass_order() == ["keyposes", "retarget", "tweak", "interpolate", "blend"]
        assert pass_order("keyposes,tweak,retarget") == ["keyposes", "tweak", "retarget"]
        assert "tweak" in registered_passes()
    with plugin.use(pm):
        with pytest.raises(Exception, match="unknown pass"):
            pass_order("keyposes,nope")
    assert calls == []  # not run by pass_order alone; see test_synthesis_convert for a run


def test_a_correction_that_would_pop_is_applied_as_far_as_the_steps_allow():
    # clear_interval's fallback: the largest fraction of a retreat that makes no DOF's largest
    # per-frame step grow (beyond its own or 0.06 rad, give or take 0.01)
    T = 21
    poses = np.zeros((T, 26))
    poses[:, 6] = np.linspace(0.0, 1.0, T)            # 0.05 rad a frame
    trial = poses.copy()
    trial[10:, 7] = 0.4                                # a 0.4 rad jump at frame 10

    class Depth:
        def of_poses(self, p, ref, tf):
            return np.maximum(0.0, 0.01 - np.asarray(p)[:, 7] * 0.01)

    out, d = geo._partial(poses, trial, Depth(), np.eye(3), np.zeros((T, 1, 4, 4)), np.arange(1, T - 1), 0, T - 1)
    jump = out[10, 7] - out[9, 7]
    assert geo._steps_kept(poses, out, 0, T - 1) and 0.07 - 0.4 / 2 ** 8 <= jump <= 0.07   # (8 halvings)
    assert np.allclose(out, poses + (jump / 0.4) * (trial - poses)) and np.allclose(d, Depth().of_poses(out[1:T - 1], None, None))
    # a correction of which even 1/256 pops: none
    wild = poses + 1e3 * (trial - poses) * (np.arange(T) % 2)[:, None]
    assert geo._partial(poses, wild, Depth(), np.eye(3), np.zeros((T, 1, 4, 4)), np.arange(1, T - 1), 0, T - 1) == (None, None)
