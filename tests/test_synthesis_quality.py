"""Synthesis quality on tiny scenes (issue 5): contact key poses keep the skin out of the object
and are stable under float-level changes of the input, the dense track is cleared between key
frames without a pop, the fast kinematics / penetration / distance gradient agree with the plain
definitions."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from hoconv import load_rig
from hoconv.hand import FINGERS, JOINT_INDEX, forward_kinematics
from hoconv_plugins.synthesis import geometry as geo
from hoconv_plugins.synthesis.keyposes import solve_contact, warm_start
from hoconv_plugins.synthesis.metrics import Penetration


@pytest.fixture(scope="module")
def rig():
    return load_rig("adult_right")


def _slab_under_pad(rig, finger="index", thickness=0.008, sink=0.003, size=0.05):
    """A thin box under the rest-pose pad of ``finger``, its outward normal against the pad normal
    and its top face ``sink`` behind the tip (the rest pose's finger is inside it); the target on
    that face at the tip."""
    import trimesh

    tip = JOINT_INDEX[f"{finger}_tip"]
    jw = geo.joint_world(rig, np.zeros((1, 26)), np.eye(3))[0]
    p = jw[tip, :3, 3]
    n_pad = jw[tip, :3, :3] @ (rig.inverse_binds()[tip][:3, :3] @ rig.tip_normals[FINGERS.index(finger)])
    n_pad /= np.linalg.norm(n_pad)
    up = -n_pad  # the surface's outward normal
    a = np.cross(up, [1.0, 0, 0]) if abs(up[0]) < 0.9 else np.cross(up, [0, 0, 1.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    R = np.stack([a, up, b], axis=1)  # box y along the normal
    top = p + up * sink  # the tip (and the pad around it) ``sink`` inside
    centre = top - up * thickness / 2
    box = trimesh.creation.box(extents=(size, thickness, size))
    v = np.asarray(box.vertices) @ R.T + centre
    target = top.copy()
    return geo.ObjectSDF([("slab", v, np.asarray(box.faces))]), target, tip


def _state(sdf):
    return SimpleNamespace(track=SimpleNamespace(part_tf=np.eye(4)[None, None]), ref=np.eye(3))


def _skin_depth(rig, sdf, pose):
    jw = geo.joint_world(rig, np.asarray(pose)[None], np.eye(3))
    return float(Penetration(rig, sdf).per_frame(jw, np.eye(4)[None, None])[0])


def test_contact_key_pose_lifts_a_finger_out_of_a_thin_part(rig):
    sdf, target, tip = _slab_under_pad(rig, sink=0.005)
    seed = np.zeros(26)
    assert _skin_depth(rig, sdf, seed) > 0.0035  # the seed's finger lies past the slab's mid-plane
    c = SimpleNamespace(finger="index", frame=0, target_obj=target)
    opts = {"tip_tolerance": 0.001, "clearance": 0.0002}
    x, info = solve_contact(_state(sdf), rig, c, [seed], opts, geo.HandSurface(rig), sdf)
    jw = geo.joint_world(rig, x[None], np.eye(3))[0]
    assert np.linalg.norm(jw[tip, :3, 3] - target) < 0.001
    assert _skin_depth(rig, sdf, x) < 0.001  # every skin vertex, the pad included


def test_contact_key_pose_is_stable_under_float_level_changes(rig):
    sdf, target, tip = _slab_under_pad(rig, sink=0.001)
    opts = {"tip_tolerance": 0.001, "clearance": 0.0002}
    surface = geo.HandSurface(rig)
    out = []
    for eps in (0.0, 3e-9, -2e-9):
        c = SimpleNamespace(finger="index", frame=0, target_obj=target + eps)
        x, _ = solve_contact(_state(sdf), rig, c, [np.zeros(26) + eps], opts, surface, sdf)
        out.append(geo.joint_world(rig, x[None], np.eye(3))[0, :, :3, 3])
    for o in out[1:]:
        assert np.abs(o - out[0]).max() < 1e-5  # 0.01 mm


def test_warm_start_varies_continuously_when_observed_poses_swap_order():
    rng = np.random.default_rng(5)
    N = 6
    wr = np.repeat(np.eye(4)[None], N, 0)
    wr[:, :3, 3] = rng.normal(scale=0.01, size=(N, 3))
    ang = rng.normal(scale=0.2, size=(N, 20))
    jn = np.zeros((N, 26, 3))
    tip = JOINT_INDEX["index_tip"]
    jn[:, tip] = [[0.0, 0, 0], [0.02, 0, 0], [-0.02, 0, 0], [0, 0.03, 0], [0, -0.04, 0], [0, 0, 0.05]]
    pkg = SimpleNamespace(states=[{"name": "s"}], arrays={"prior/s/angles": ang, "prior/s/wrist": wr,
                                                          "prior/s/joints": jn}, path=None)
    # targets either side of the point where observed poses 1 and 2 are equally near
    a = warm_start(pkg, "s", SimpleNamespace(finger="index", target_obj=np.array([1e-9, 0.0, 0.0])), np.eye(3))
    b = warm_start(pkg, "s", SimpleNamespace(finger="index", target_obj=np.array([-1e-9, 0.0, 0.0])), np.eye(3))
    assert np.abs(a - b).max() < 1e-6
    # and a target on an observed tip (nearer than every other) leans towards that pose
    c = warm_start(pkg, "s", SimpleNamespace(finger="index", target_obj=jn[3, tip]), np.eye(3))
    assert np.abs(c[6:] - ang[3]).max() < np.abs(c[6:] - ang[0]).max()


def test_fast_kinematics_matches_forward_kinematics(rig):
    rng = np.random.default_rng(1)
    P = rng.normal(size=(40, 26)) * 0.5
    ref = geo.rotvec_to_matrix(np.array([0.3, -0.2, 0.1]))
    want = forward_kinematics(geo.wrist_matrix(P, ref), rig.local_rotations(P[:, 6:]), rig.rest_translations)
    np.testing.assert_allclose(geo.joint_world(rig, P, ref), want, atol=1e-12)


def test_penetration_per_frame_is_the_deepest_skin_vertex(rig):
    import trimesh
    box = trimesh.creation.box(extents=(0.2, 0.02, 0.2))
    box.apply_translation((0.0, -0.02, -0.1))
    sdf = geo.ObjectSDF([("box", np.asarray(box.vertices), np.asarray(box.faces))])
    rng = np.random.default_rng(2)
    P = np.zeros((5, 26))
    P[:, 6:] = rng.uniform(-0.2, 0.6, size=(5, 20))
    P[:, 1] = np.linspace(-0.01, 0.03, 5)
    jw = geo.joint_world(rig, P, np.eye(3))
    tf = np.repeat(np.eye(4)[None, None], 5, 0)
    got = Penetration(rig, sdf).per_frame(jw, tf)
    want = [max(0.0, -float(sdf.sd(rig.skin(jw[t]), tf[t]).min())) for t in range(5)]
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert max(want) > 0.001


def test_distance_gradient_matches_finite_differences():
    import trimesh
    box = trimesh.creation.box(extents=(0.1, 0.02, 0.06))
    sdf = geo.ObjectSDF([("box", np.asarray(box.vertices), np.asarray(box.faces))])
    pts = np.array([[0.0, 0.013, 0.0], [0.02, -0.004, 0.01], [0.07, 0.02, 0.0], [-0.01, 0.0, 0.025]])
    tf = np.eye(4)[None]
    d, g = sdf.sd_grad(pts, tf, margin=0.05)
    np.testing.assert_allclose(d, sdf.sd(pts, tf), atol=1e-6)
    h = 1e-4
    fd = np.stack([(sdf.sd(pts + h * e, tf) - sdf.sd(pts - h * e, tf)) / (2 * h) for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(g, fd, atol=2e-2)


def test_a_distance_asked_again_is_the_same_and_any_change_is_asked_anew():
    """``sd`` remembers its last answer: the same points, part pose and margin give it again (a
    copy: changing it changes nothing), a moved point, part or another margin is queried."""
    import trimesh
    box = trimesh.creation.box(extents=(0.1, 0.02, 0.06))
    sdf = geo.ObjectSDF([("box", np.asarray(box.vertices), np.asarray(box.faces))])
    pts = np.array([[0.0, 0.013, 0.0], [0.02, -0.004, 0.01], [0.07, 0.02, 0.0]])
    tf = np.eye(4)[None]
    first = sdf.sd(pts, tf, margin=0.05)
    np.testing.assert_allclose(first, [0.003, -0.006, np.hypot(0.02, 0.01)], atol=1e-9)
    again = sdf.sd(pts.copy(), tf.copy(), margin=0.05)
    np.testing.assert_array_equal(again, first)
    again[:] = 7.0
    np.testing.assert_array_equal(sdf.sd(pts, tf, margin=0.05), first)
    moved = tf.copy()
    moved[0, 1, 3] = 0.001                      # the part 1 mm up
    np.testing.assert_allclose(sdf.sd(pts, moved, margin=0.05), [0.002, -0.005, np.hypot(0.02, 0.009)], atol=1e-9)
    np.testing.assert_allclose(sdf.sd(pts + [0, 0.001, 0], tf, margin=0.05)[0], 0.004, atol=1e-9)
    assert sdf.sd(pts, tf, margin=0.01)[2] == 0.01          # beyond the margin: +margin


def _palm_inside(rig, pose, sdf, tf, clearance=0.0002):
    w, j = np.asarray(rig.skin_weights), np.asarray(rig.skin_joints)
    idx = np.flatnonzero(np.isin(j[np.arange(len(j)), np.argmax(w, axis=1)], geo.PALM_JOINTS))
    v = rig.skin(geo.joint_world(rig, np.asarray(pose)[None], np.eye(3))[0])[idx]
    return float(sdf.sd(v, tf).min()) < clearance - 1e-6


def test_a_palm_the_back_of_the_hand_cannot_free_is_pushed_out_the_way_out(rig):
    """The palm's side 8 mm into a part that runs on for 13 cm behind the back of the hand: pushed
    along the back (4 cm at most) it stays in, so it is pushed out sideways (the way out of its
    vertices inside), and only where asked (``way_out``; a contact's pose is not); a palm that the
    back of the hand frees still goes that way."""
    import trimesh
    pose = np.zeros(26)
    tf = np.eye(4)[None]
    side = trimesh.creation.box(bounds=[(0.045, -0.05, -0.2), (0.2, 0.15, 0.1)])   # palm x reaches 0.0528
    sdf = geo.ObjectSDF([("side", np.asarray(side.vertices), np.asarray(side.faces))])
    assert _palm_inside(rig, pose, sdf, tf)
    same, push = geo.palm_push(rig, pose, np.eye(3), sdf, tf)
    assert push == 0.0 and np.array_equal(same, pose)
    out, push = geo.palm_push(rig, pose, np.eye(3), sdf, tf, way_out=True)
    move = out[:3] - pose[:3]
    assert 0.0075 < push < 0.0095 and move[0] < -0.0075 and np.abs(move[1:]).max() < 0.001
    np.testing.assert_array_equal(out[3:], pose[3:])
    assert not _palm_inside(rig, out, sdf, tf)
    # a small part 2 cm beyond the palm on the way out: the first free push, not one past it
    block = trimesh.creation.box(bounds=[(-0.064, -0.05, -0.2), (-0.056, 0.15, 0.1)])
    sdf2 = geo.ObjectSDF([("side", np.asarray(side.vertices), np.asarray(side.faces)),
                          ("block", np.asarray(block.vertices), np.asarray(block.faces))])
    out2, push2 = geo.palm_push(rig, pose, np.eye(3), sdf2, np.repeat(tf, 2, axis=0).reshape(2, 4, 4), way_out=True)
    assert abs(push2 - push) < 1e-4 and not _palm_inside(rig, out2, sdf2, np.repeat(tf, 2, axis=0).reshape(2, 4, 4))
    below = trimesh.creation.box(bounds=[(-0.3, -0.2, -0.3), (0.3, -0.02, 0.3)])      # palm y reaches -0.0245
    sdf = geo.ObjectSDF([("below", np.asarray(below.vertices), np.asarray(below.faces))])
    out, push = geo.palm_push(rig, pose, np.eye(3), sdf, tf, way_out=True)
    assert 0.004 < push < 0.006 and np.array_equal(out[[0, 2]], pose[[0, 2]]) and not _palm_inside(rig, out, sdf, tf)


def test_clearing_a_frozen_hand_that_a_part_moves_into_has_no_pop(rig):
    """A (thick) box rises into a frozen hand between two key frames and goes back: the dense
    track is cleared (much less depth) and the key frames and the steps next to them are left
    alone."""
    import trimesh
    box = trimesh.creation.box(extents=(0.2, 0.06, 0.2))
    sdf = geo.ObjectSDF([("box", np.asarray(box.vertices), np.asarray(box.faces))])
    pose = np.zeros(26)
    pose[6:] = 0.3
    T = 31
    poses = np.repeat(pose[None], T, 0)
    # the box rises under the hand and goes back (largest at the middle)
    jw = geo.joint_world(rig, pose[None], np.eye(3))
    low = float(rig.skin(jw[0])[:, 1].min())
    lift = low - 0.03 + 0.005 * np.sin(np.linspace(0, np.pi, T))  # the top face up to 5 mm into the hand
    tf = np.repeat(np.eye(4)[None, None], T, 0)
    tf[:, 0, 1, 3] = lift
    pen = Penetration(rig, sdf, stride=4)
    full = Penetration(rig, sdf)
    before = full.per_frame(geo.joint_world(rig, poses, np.eye(3)), tf)
    assert before.max() > 0.003
    out = geo.clear_interval(rig, poses, np.eye(3), sdf, tf, 0, T - 1, penetration=pen)
    after = full.per_frame(geo.joint_world(rig, out, np.eye(3)), tf)
    assert after.max() < 0.5 * before.max() and after.sum() < 0.5 * before.sum()
    np.testing.assert_array_equal(out[[0, -1]], poses[[0, -1]])
    steps = np.abs(np.diff(out, axis=0)).max(axis=1)
    # eased in and out at the key frames (sin^2: the first step is a fraction of the largest one)
    assert steps[0] < 0.3 * steps.max() and steps[-1] < 0.3 * steps.max()
    assert steps.max() < 0.2


def test_blend_has_no_jump_at_its_key_frames():
    """Equation (3) spreads the gap to the next transition over the increments: at the segment's
    key frames the step is no larger than the replay's own plus the spread share."""
    from hoconv_plugins.synthesis.blend import blend
    from hoconv_plugins.synthesis.state import Segment, SynthState

    times = np.linspace(0.0, 1.0, 31)
    replay = np.zeros((31, 26))
    replay[:, 6:] = 0.4 * np.sin(np.pi * times)[:, None]
    theta1 = np.full(26, 0.5)
    seg = Segment(0.0, 1.0, times, replay, theta1)
    tr = SimpleNamespace(times=times)
    st = SynthState(track=tr, package=None, rig=None, demonstrator=None, hand=None, ref=np.eye(3), options={},
                    segments=(seg,), poses=np.zeros((31, 26)))
    out = blend(alpha=10.0)(st).poses
    own = np.abs(np.diff(replay, axis=0)).max()
    share = np.abs(replay[-1] - theta1).max() * 10.0 / (1 + 30 * 10.0)
    steps = np.abs(np.diff(out, axis=0)).max(axis=1)
    assert steps[0] <= own + share + 1e-12 and steps[-1] <= own + share + 1e-12
    np.testing.assert_allclose(out[0], replay[0])


def test_thin_part_detection(rig):
    """Points across a thin slab disagree on the way out (both faces pull); a shallow entry into a
    thick box agrees."""
    import trimesh
    surface = geo.HandSurface(rig)
    P = surface.points(geo.joint_world(rig, np.zeros((1, 26)), np.eye(3)))[0]
    c = P.mean(axis=0)
    for extents, centre, thin in [((0.3, 0.004, 0.3), c, True),
                                  ((0.3, 0.2, 0.3), c - np.array([0.0, 0.1 - 0.002, 0.0]) + [0, P[:, 1].min() - c[1], 0], False)]:
        box = trimesh.creation.box(extents=extents)
        box.apply_translation(centre)
        sdf = geo.ObjectSDF([("box", np.asarray(box.vertices), np.asarray(box.faces))])
        assert geo.through_thin_part(rig, np.zeros(26), np.eye(3), sdf, np.eye(4)[None], surface, 0.0005) is thin


def _plate_below_hand(rig, thickness=0.004, gap=0.004):
    """A thin horizontal plate ``gap`` below the rest-pose hand's lowest skin vertex."""
    import trimesh
    jw = geo.joint_world(rig, np.zeros((1, 26)), np.eye(3))
    V = rig.skin(jw[0])
    low = float(V[:, 1].min())
    c = V.mean(axis=0)
    box = trimesh.creation.box(extents=(0.4, thickness, 0.4))
    box.apply_translation([c[0], low - gap - thickness / 2, c[2]])
    return geo.ObjectSDF([("plate", np.asarray(box.vertices), np.asarray(box.faces))])


def test_detour_lifts_the_hand_over_a_thin_part_between_two_keys(rig):
    """Between two key poses above a thin plate the in-between path dips through it (as a sweep
    between two grips can): the clearing lifts off, travels and descends, leaving the keys and the
    finger angles alone and the per-frame steps small."""
    sdf = _plate_below_hand(rig)
    T = 41
    poses = np.zeros((T, 26))
    poses[:, 0] = np.linspace(-0.03, 0.03, T)
    poses[:, 1] = -0.012 * np.sin(np.linspace(0, np.pi, T))  # 12 mm down: through the 4 mm plate
    tf = np.repeat(np.eye(4)[None, None], T, 0)
    full = Penetration(rig, sdf)
    before = full.per_frame(geo.joint_world(rig, poses, np.eye(3)), tf)
    assert before.max() > 0.0015 and before[[0, -1]].max() == 0.0
    out = geo.clear_interval(rig, poses, np.eye(3), sdf, tf, 0, T - 1, penetration=Penetration(rig, sdf, stride=4))
    after = full.per_frame(geo.joint_world(rig, out, np.eye(3)), tf)
    assert after.max() < 0.001
    np.testing.assert_array_equal(out[[0, -1]], poses[[0, -1]])
    np.testing.assert_array_equal(out[:, 6:], poses[:, 6:])
    assert np.abs(np.diff(out[:, :3], axis=0)).max() < 0.006
    # deterministic, and the same within float noise for an input changed by 1e-9
    again = geo.clear_interval(rig, poses + 1e-9, np.eye(3), sdf, tf, 0, T - 1, penetration=Penetration(rig, sdf, stride=4))
    assert np.abs(again - out).max() < 1e-5


def test_retreat_clears_a_part_that_closes_onto_a_frozen_hand_at_the_end(rig):
    """After the last key a part moves into the frozen hand and stays (a display closing with no
    observed transition): the hand backs away from it, eased in from the key, and stays clear."""
    sdf = _plate_below_hand(rig, thickness=0.03, gap=0.01)
    T = 40
    poses = np.repeat(np.zeros(26)[None], T, 0)
    tf = np.repeat(np.eye(4)[None, None], T, 0)
    tf[:, 0, 1, 3] = 0.016 * np.clip((np.arange(T) - 15) / 10.0, 0.0, 1.0)  # rises 16 mm, then stays
    full = Penetration(rig, sdf)
    before = full.per_frame(geo.joint_world(rig, poses, np.eye(3)), tf)
    assert before[-1] > 0.003 and before[0] == 0.0
    out = geo.clear_interval(rig, poses, np.eye(3), sdf, tf, 0, T - 1, penetration=Penetration(rig, sdf, stride=4),
                             open_end=True)
    after = full.per_frame(geo.joint_world(rig, out, np.eye(3)), tf)
    assert after.max() < 0.001
    np.testing.assert_array_equal(out[0], poses[0])
    assert np.abs(np.diff(out, axis=0)).max() < 0.07


def test_a_frozen_hand_backs_away_as_fast_as_a_part_closes_through_it_without_a_pop(rig):
    """Right after the last key a thin plate starts to rise through the curled, frozen hand and
    goes on for 4 cm (a display closing onto a hand whose observed transition was not captured):
    no local correction helps and a retreat eased in over the usual few frames would snap the
    fingers open (it was refused: the plate stayed 2 mm in). The hand follows the plate instead,
    backing away and relaxing frame by frame: clear, the key untouched, no finger faster than
    0.05 rad a frame."""
    import trimesh
    T = 60
    pose = np.zeros(26)
    pose[6:] = 0.8 * np.array([d.kind == "flex" for d in rig.dofs])
    poses = np.repeat(pose[None], T, 0)
    V = rig.skin(geo.joint_world(rig, pose[None], np.eye(3))[0])
    low, c = float(V[:, 1].min()), V.mean(axis=0)
    box = trimesh.creation.box(extents=(0.4, 0.004, 0.4))
    box.apply_translation([c[0], low - 0.0025, c[2]])
    sdf = geo.ObjectSDF([("plate", np.asarray(box.vertices), np.asarray(box.faces))])
    tf = np.repeat(np.eye(4)[None, None], T, 0)
    tf[:, 0, 1, 3] = 0.04 * np.clip((np.arange(T) - 1) / 40.0, 0.0, 1.0)
    full = Penetration(rig, sdf)
    before = full.per_frame(geo.joint_world(rig, poses, np.eye(3)), tf)
    assert before.max() > 0.0015 and before[0] == 0.0
    out = geo.clear_interval(rig, poses, np.eye(3), sdf, tf, 0, T - 1, penetration=Penetration(rig, sdf, stride=4),
                             open_end=True)
    after = full.per_frame(geo.joint_world(rig, out, np.eye(3)), tf)
    assert after.max() < 0.0008
    np.testing.assert_array_equal(out[0], poses[0])
    assert np.abs(np.diff(out[:, 6:], axis=0)).max() <= 0.05 + 1e-9
    assert np.all(np.diff(np.abs(out[:, 6:] - pose[6:]).sum(axis=1)) >= -1e-12)   # it never comes back


def _replay_scene(wrist, angles, rel):
    """A state with one object transition a -> b and a package holding one observed transition."""
    from hoconv_plugins.synthesis.state import SynthState
    arrays = {"transition/0/times": rel, "transition/0/wrist": wrist, "transition/0/angles": angles}
    pkg = SimpleNamespace(transitions=[{"from": "a", "to": "b", "duration": float(rel[-1] - rel[0])}], arrays=arrays)
    times = np.linspace(0.0, 2.0, 61)
    tr = SimpleNamespace(src="a", dst="b", start=0.8, end=0.8 + float(rel[-1] - rel[0]), midpoint=1.0)
    track = SimpleNamespace(times=times, transitions=[tr], contacts=())
    return SynthState(track=track, package=pkg, rig=None, demonstrator=None, hand=None, ref=np.eye(3), options={})


def test_a_replay_follows_the_object_while_it_moves_and_keeps_its_pace_around_it():
    """An observed transition of 0.2 s animated ten times slower (2 s): the hand's replay while the
    object moves is stretched to it exactly (the hand drives the part), before and after it
    by at most ``max_stretch``; at a ratio within the limits the stretch is one ratio throughout."""
    from hoconv_plugins.synthesis.keyposes import DEFAULTS, place_segments
    from hoconv_plugins.synthesis.state import SynthState
    rel = np.linspace(-0.6, 0.6, 37)                     # observed: 0.2 s transition, hand +-0.6 s
    wrist = np.repeat(np.eye(4)[None], len(rel), 0)
    arrays = {"transition/0/times": rel, "transition/0/wrist": wrist, "transition/0/angles": np.zeros((len(rel), 20))}
    pkg = SimpleNamespace(transitions=[{"from": "a", "to": "b", "duration": 0.2}], arrays=arrays)

    def placed(duration, **opts):
        tr = SimpleNamespace(src="a", dst="b", start=5.0 - duration / 2, end=5.0 + duration / 2, midpoint=5.0)
        track = SimpleNamespace(times=np.linspace(0.0, 10.0, 301), transitions=[tr], contacts=())
        st = SynthState(track=track, package=pkg, rig=None, demonstrator=None, hand=None, ref=np.eye(3), options={})
        return place_segments(st, dict(DEFAULTS, **opts))[0][0].times

    t = placed(2.0)                                      # ratio 10, max_stretch 4
    inside = np.abs(rel) <= 0.1 + 1e-12
    np.testing.assert_allclose(t[inside], 5.0 + 10.0 * rel[inside], atol=1e-12)
    np.testing.assert_allclose(t[0], 5.0 - 1.0 - 4.0 * 0.5, atol=1e-12)
    np.testing.assert_allclose(t[-1], 5.0 + 1.0 + 4.0 * 0.5, atol=1e-12)
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(placed(0.5), 5.0 + 2.5 * rel, atol=1e-12)   # ratio 2.5: uniform


def test_a_replay_with_an_implausibly_fast_wrist_is_not_replayed():
    """An observed transition whose wrist spins about the object (a mis-registered object pose)
    is left out with a warning; a plausible one is placed."""
    from hoconv import so3
    from hoconv_plugins.synthesis.keyposes import DEFAULTS, place_segments, wrist_speed
    rel = np.linspace(-0.2, 0.2, 13)
    ang = np.linspace(0.0, 8 * np.pi, 13)  # 4 turns in 0.4 s
    wrist = np.repeat(np.eye(4)[None], 13, 0)
    wrist[:, :3, :3] = so3.to_matrix(so3.from_axis_angle(np.array([0.0, 1.0, 0.0]), ang))
    wrist[:, 0, 3], wrist[:, 2, 3] = 0.13 * np.cos(ang), 0.13 * np.sin(ang)
    turn, speed = wrist_speed(rel, wrist)
    assert turn > 15.0 and speed > 2.0
    segs, warnings = place_segments(_replay_scene(wrist, np.zeros((13, 20)), rel), dict(DEFAULTS))
    assert not segs and any("implausibly fast" in w for w in warnings)
    calm = np.repeat(np.eye(4)[None], 13, 0)
    calm[:, 0, 3] = np.linspace(0.1, 0.12, 13)
    segs, warnings = place_segments(_replay_scene(calm, np.zeros((13, 20)), rel), dict(DEFAULTS))
    assert len(segs) == 1 and not warnings


def test_a_tracker_jump_in_a_replayed_finger_angle_is_low_passed():
    """A finger angle that jumps 0.8 rad in one observed frame is smoothed until it turns no faster
    than ``max_replay_rate`` (or 5 passes); a slow replay gets the single default pass."""
    from hoconv_plugins.synthesis.keyposes import DEFAULTS, place_segments, smooth_replay
    rel = np.linspace(-0.2, 0.2, 13)
    wrist = np.repeat(np.eye(4)[None], 13, 0)
    jump = np.zeros((13, 20))
    jump[7:, 3] = 0.8
    seg = place_segments(_replay_scene(wrist, jump, rel), dict(DEFAULTS))[0][0]
    rate = np.abs(np.diff(seg.poses[:, 6:], axis=0)).max() / (rel[1] - rel[0])
    once = np.abs(np.diff(smooth_replay(jump, 1), axis=0)).max() / (rel[1] - rel[0])
    assert rate < 0.6 * once
    np.testing.assert_allclose(seg.poses[:, 6:], smooth_replay(jump, 5), atol=1e-12)  # 1 + 4 more (the cap)
    slow = np.zeros((13, 20))
    slow[:, 3] = np.linspace(0.0, 0.3, 13)  # 0.75 rad/s
    seg = place_segments(_replay_scene(wrist, slow, rel), dict(DEFAULTS))[0][0]
    np.testing.assert_allclose(seg.poses[:, 6:], smooth_replay(slow, 1), atol=1e-12)


def test_the_wrist_wander_of_a_holding_hand_is_low_passed_and_a_reach_is_kept():
    """A hand holding the object (its wrist still in the object's frame) replayed from a tracker
    with 3 mm of wander, then a 6 cm reach at 0.16 m/s, then holding again: the holds lose most of
    their wander and stay where they are (the reach is not smeared into them), the reach's
    middle frames are replayed as observed, the finger angles are not touched."""
    from hoconv_plugins.synthesis.keyposes import hold_wrist
    fps = 30.0
    t = np.arange(90) / fps
    true = np.zeros((90, 3))
    true[40:50, 0] = np.linspace(0.0, 0.06, 12)[1:-1]
    true[50:, 0] = 0.06
    rng = np.random.default_rng(3)
    wander = 0.003 * np.sin(2 * np.pi * 1.3 * t + rng.uniform(0, 6, 3)[:, None]).T
    poses = np.zeros((90, 26))
    poses[:, :3] = true + wander
    poses[:, 3:6] = 0.01 * np.sin(2 * np.pi * 1.1 * t)[:, None]
    poses[:, 6:] = rng.normal(size=(90, 20))
    out = hold_wrist(t, poses, 1.0, 0.08)
    np.testing.assert_array_equal(out[:, 6:], poses[:, 6:])
    np.testing.assert_array_equal(out[43:47, :6], poses[43:47, :6])       # the reach, as observed
    for a, b in ((0, 30), (62, 90)):                                      # the holds
        before = np.abs(poses[a:b, :3] - true[a:b]).max()
        after = np.abs(out[a:b, :3] - true[a:b]).max()
        assert after < 0.5 * before and after < 0.0015
        assert np.abs(out[a:b, 3:6]).max() < 0.5 * np.abs(poses[a:b, 3:6]).max()
    # no frame jumps where a hold meets the reach: away from the reach's own steps no step is
    # larger than the tracker's (within 15 %)
    step = np.linalg.norm(np.diff(out[:, :3], axis=0), axis=1)
    raw = np.linalg.norm(np.diff(poses[:, :3], axis=0), axis=1)
    still = np.r_[0:39, 50:89]
    assert step[still].max() <= 1.15 * raw[still].max()
    np.testing.assert_array_equal(hold_wrist(t, poses, 0.0, 0.08), poses)


def test_the_wrist_of_a_short_or_turning_replay_is_kept_whole():
    """hold_wrist on 4 and 5 frames, on times that do not increase (a repeated frame: kept as
    is), and on a hand turning 90 degrees in half a second without moving (a turn, not a hold:
    replayed as observed)."""
    from hoconv_plugins.synthesis.keyposes import hold_wrist
    t = np.arange(16) / 30.0
    rng = np.random.default_rng(5)
    poses = np.zeros((16, 26))
    poses[:, :6] = 0.002 * rng.normal(size=(16, 6))
    for n in (4, 5):
        out = hold_wrist(t[:n], poses[:n], 1.0, 0.08)
        assert out.shape == (n, 26) and np.all(np.isfinite(out))
        assert np.abs(out[:, :3] - out[:, :3].mean(0)).max() < np.abs(poses[:n, :3] - poses[:n, :3].mean(0)).max()
    same = t.copy()
    same[8] = same[7]
    np.testing.assert_array_equal(hold_wrist(same, poses, 1.0, 0.08), poses)
    turn = np.zeros((16, 26))
    turn[:, 5] = np.linspace(0.0, np.pi / 2, 16)        # about z, in place: 3.1 rad/s
    np.testing.assert_array_equal(hold_wrist(t, turn, 1.0, 0.08, 1.0), turn)


def test_a_contact_inside_a_replay_starts_from_it_only_if_the_replay_does_that_contact(rig):
    """The replayed transition's pose is the first seed of a contact it is making (its tip near
    the target); a replay doing something else there (reaching for another part) is no seed: the
    state's observed poses are."""
    from hoconv_plugins.synthesis.keyposes import DEFAULTS, contact_seeds, warm_start
    from hoconv_plugins.synthesis.state import Segment, SynthState
    tip = JOINT_INDEX["index_tip"]
    base = np.zeros(26)
    jw = geo.joint_world(rig, base[None], np.eye(3))[0]
    target = jw[tip, :3, 3] + [0.0, 0.0, 0.004]
    wrist = np.repeat(np.eye(4)[None], 3, 0)
    arrays = {"prior/s/angles": np.zeros((3, 20)), "prior/s/wrist": wrist,
              "prior/s/joints": np.repeat(jw[None, :, :3, 3], 3, 0)}
    pkg = SimpleNamespace(states=[{"name": "s"}], arrays=arrays, path=None)
    state = SynthState(track=None, package=pkg, rig=rig, demonstrator=rig, hand=rig, ref=np.eye(3), options={})
    c = SimpleNamespace(finger="index", time=1.0, frame=30, target_obj=target)
    ws = warm_start(pkg, "s", c, np.eye(3))

    def seg(offset):
        poses = np.repeat(base[None], 5, 0)
        poses[:, 0] += offset  # the replayed wrist this far along x
        return Segment(0.5, 1.5, np.linspace(0.5, 1.5, 5), poses, poses[-1].copy(), {})

    near = contact_seeds(state, [seg(0.01)], c, "s", dict(DEFAULTS))
    assert len(near) == 2 and near[0][0] == pytest.approx(0.01) and np.allclose(near[1], ws)
    far = contact_seeds(state, [seg(0.08)], c, "s", dict(DEFAULTS))
    assert len(far) == 1 and np.allclose(far[0], ws)
    outside = contact_seeds(state, [seg(0.0)], SimpleNamespace(**{**vars(c), "time": 1.8}), "s", dict(DEFAULTS))
    assert len(outside) == 1


@pytest.mark.parametrize("example", ["phone_dial", "camera_zoom", "cup_pour", "pestle_crush"])
def test_bundled_examples_meet_the_quality_targets(tmp_path, example):
    """Issue 5's figures on the bundled examples with the bundled packages: every contact within
    1 mm, penetration at most 2 mm (at most 0.5 mm mean of the per-frame maxima), no slip over
    2 mm while the object is carried."""
    from pathlib import Path

    from hoconv import api
    src = Path(__file__).resolve().parents[1] / "examples" / f"{example}.glb"
    out = tmp_path / "out.glb"
    api.convert(src, out)
    m = api.read(out).summary()["hoconv"]["metrics"]
    assert m["contact_error_mm"] <= 1.0
    assert m["penetration_max_mm"] <= 2.0 and m["penetration_mean_mm"] <= 0.5, m
    assert m["slip_mm"] <= 2.0


def test_a_replay_shorter_than_two_frames_is_not_a_segment():
    """An observed transition that covers fewer than two frames of the animation (here 20 ms at
    30 frames/s) would leave the blend pass nothing to blend: it is dropped."""
    from hoconv_plugins.synthesis.keyposes import DEFAULTS, place_segments
    rel = np.linspace(-0.01, 0.01, 3)
    wrist = np.repeat(np.eye(4)[None], 3, 0)
    opts = dict(DEFAULTS, min_stretch=1.0, max_stretch=1.0)
    segs, _ = place_segments(_replay_scene(wrist, np.zeros((3, 20)), rel), opts)
    assert segs == []
    rel = np.linspace(-0.05, 0.05, 3)   # 100 ms: three frames
    segs, _ = place_segments(_replay_scene(wrist, np.zeros((3, 20)), rel), opts)
    assert len(segs) == 1
    # shorter than min_replay (a replay cut down to a frame or two: a jump, not a motion): dropped
    rel = np.linspace(-0.04, 0.04, 3)   # 80 ms, still three frames
    assert place_segments(_replay_scene(wrist, np.zeros((3, 20)), rel), opts)[0] == []
    assert len(place_segments(_replay_scene(wrist, np.zeros((3, 20)), rel), dict(opts, min_replay=0.0))[0]) == 1


def test_a_retargeted_replay_is_low_passed_once_more(tmp_path, rig):
    """The retarget pass smooths a replay's finger angles on the rig (``smooth_retargeted``
    passes of [1, 2, 1] / 4) after the tip-keeping fit; the wrist is left as fitted."""
    from hoconv import package, read
    from hoconv_plugins.synthesis.keyposes import smooth_replay
    from hoconv_plugins.synthesis.pipeline import _reference_rotation
    from hoconv_plugins.synthesis.retarget import retarget
    from hoconv_plugins.synthesis.state import Segment, SynthState
    from hoconv_plugins.synthesis.track import object_track
    from synthesis_fixtures import PACKAGE, tiny_phone
    pkg = package.load(PACKAGE)
    track = object_track(read(tiny_phone(tmp_path / "p.glb")), pkg)
    demo, ref = geo.demonstrator_rig(pkg), _reference_rotation(pkg)
    a = pkg.arrays
    poses = geo.make_pose(a["transition/0/wrist"], a["transition/0/angles"], ref)
    poses[len(poses) // 2:, 6 + 10] += 0.3   # a jump in the middle finger
    t = np.linspace(0.2, 1.2, len(poses))
    st = SynthState(track=track, package=pkg, rig=rig, demonstrator=demo, hand=demo, ref=ref, options={"_sdf": None},
                    segments=(Segment(0.2, 1.2, t, poses, poses[-1].copy()),))
    raw = retarget(smooth_retargeted=0)(st).segments[0].poses
    out = retarget()(st).segments[0].poses
    np.testing.assert_array_equal(out[:, :6], raw[:, :6])
    np.testing.assert_allclose(out[:, 6:], smooth_replay(raw[:, 6:], 1), atol=1e-15)
    assert np.abs(np.diff(out[:, 6:], axis=0)).max() < np.abs(np.diff(raw[:, 6:], axis=0)).max()


def test_a_correction_may_not_pop_where_the_path_is_slow_whatever_the_track_does_elsewhere():
    """A detour / retreat between two keys is measured against the path's own steps there: a fast
    observed transition elsewhere in the track (0.4 rad in a frame) does not allow a 0.18 rad step
    where the interpolated path moves 0.03 rad a frame (steps up to 0.06 rad are no pop)."""
    from hoconv_plugins.synthesis.geometry import _no_new_pop
    poses = np.zeros((30, 26))
    poses[:, 6] = np.r_[np.zeros(5), np.full(25, 0.4)]          # a jump at frame 5 (a replay)
    poses[10:21, 7] = np.linspace(0.0, 0.3, 11)                   # the slow path over frames 10..20
    poses[21:, 7] = 0.3
    trial = poses.copy()
    trial[15:21, 7] = 0.3                                          # half of the move in one frame
    trial[14, 7] = 0.12
    assert not _no_new_pop(poses, trial, 10, 20)
    gentle = poses.copy()
    gentle[10:21, 7] = 0.3 * (np.linspace(0.0, 1.0, 11) ** 1.3)   # uneven, steps <= 0.05 rad
    assert _no_new_pop(poses, gentle, 10, 20)
