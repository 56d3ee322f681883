"""Object pose stage (training): ICP variants, free-space term, symmetric objects."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hoconv_plugins.capture_ingest import geometry


def _pose(rotvec, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def _rot_err(A, B):
    return geometry._rot_deg(A, B)


@pytest.fixture(scope="module")
def phone():
    return geometry.declared_object("phone", n_points=6000)


def test_track_icp_recovers_pose_and_articulation(phone):
    """Joint pose + hinge ICP on a front-facing partial scan of the open-ish phone."""
    grid = geometry.ModelGrid(phone, n=41)
    a_true = 1.1
    P, N = phone.posed({"hinge": a_true})
    G = _pose([0.2, -0.4, 0.1], [0.02, 0.15, -0.05])         # world_from_object
    view_dir = np.array([0.0, -0.45, -0.9])
    front = (N @ G[:3, :3].T) @ view_dir < 0
    src = (P @ G[:3, :3].T + G[:3, 3])[front][::3]
    # start: 1.7 mm and ~1 degree off, the hinge half a grid step off (the tracker's grid search
    # at the predicted pose gives such a start)
    T0 = np.linalg.inv(_pose([0.21, -0.39, 0.11], [0.021, 0.1515, -0.049]))
    T, a, rmse, frac = geometry.track_icp(src, grid, T0, a_true - 0.03, iterations=20, trim=0.95)
    E = np.linalg.inv(T)
    assert np.linalg.norm(E[:3, 3] - G[:3, 3]) < 3e-4
    assert _rot_err(E, G) < 0.3
    assert abs(a - a_true) < 0.01
    # a rigid grid: the same call is plain point-to-plane ICP
    cam = geometry.declared_object("camera", n_points=3000)
    rg = geometry.ModelGrid(geometry.DeclaredObject(**{**cam.__dict__, "parts": {}, "state_articulations": []}))
    assert not rg.articulated and len(rg.values) == 1
    src = cam.rigid_pts[::3] @ G[:3, :3].T + G[:3, 3]
    T, a, _, _ = geometry.track_icp(src, rg, np.linalg.inv(_pose([0.21, -0.39, 0.11], [0.022, 0.151, -0.048])), 0.0,
                                    iterations=20, trim=1.0)
    assert a == 0.0 and np.allclose(np.linalg.inv(T), G, atol=1e-3)


def test_degenerate_spin_keeps_the_prediction():
    """A surface of revolution: ICP fixes its tilt and position but leaves the unobservable spin at
    the start value instead of letting the noise turn it."""
    obj = geometry.declared_object("pestle", n_points=6000)
    assert obj.symmetry_axis
    assert not geometry.declared_object("cup", n_points=3000).symmetry_axis   # the handle
    rng = np.random.default_rng(0)
    G = _pose([0.3, 0.0, 0.1], [0.1, 0.05, 0.0])
    src = obj.rigid_pts[::2] @ G[:3, :3].T + G[:3, 3] + rng.normal(0, 0.001, (len(obj.rigid_pts[::2]), 3))
    spin = _pose([0.0, 0.4, 0.0], [0.0, 0.0, 0.0])              # 23 degrees about the object axis
    start = G @ spin @ _pose([0.02, 0.0, -0.02], [0.002, -0.001, 0.002])
    T, _, _ = geometry.icp(src, obj.rigid_pts, obj.rigid_nrm, np.linalg.inv(start), iterations=30, trim=1.0,
                           min_eig=0.02)
    E = np.linalg.inv(T)
    assert np.linalg.norm(E[:3, 3] - G[:3, 3]) < 1e-3
    assert np.degrees(np.arccos(np.clip(E[:3, 1] @ G[:3, 1], -1, 1))) < 0.5     # the axis is found
    assert abs(_rot_err(E, G @ spin)) < 1.0                                     # the spin is kept
    # the convention for the unobservable spin: no twist about the axis relative to the world
    Z = geometry.zero_twist(E)
    assert np.allclose(Z[:3, 1], E[:3, 1], atol=1e-9) and np.allclose(Z[:3, 3], E[:3, 3])
    assert _rot_err(Z, geometry.zero_twist(G)) < 0.5
    tilt = _pose([0.0, 0.0, 0.3], [0.0, 0.0, 0.0])
    assert np.allclose(geometry.zero_twist(tilt @ _pose([0.0, 1.3, 0.0], [0, 0, 0])), tilt, atol=1e-9)


def _top_view(phone, h=0.6, occlude_below_z=-0.01):
    """Depth image of the closed phone (identity pose) on a table, seen straight down from height
    h; the top face's part with z < occlude_below_z is covered (a hand): no scan points there."""
    W, H = 640, 480
    K = np.array([[600.0, 0, W / 2 - 0.5], [0, 600.0, H / 2 - 0.5], [0, 0, 1]])
    world_from_cam = np.eye(4)
    world_from_cam[:3, :3] = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    world_from_cam[:3, 3] = [0.0, h, 0.0]
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rx, ry = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    P, _ = phone.posed({"hinge": 0.0})
    top = float(P[:, 1].max())
    zc_top = h - top
    x, z = rx * zc_top, ry * zc_top                 # world x, z of the ray at the top face height
    lo, hi = P.min(0), P.max(0)
    on = (x > lo[0] + 0.0005) & (x < hi[0] - 0.0005) & (z > lo[2] + 0.0005) & (z < hi[2] - 0.0005)
    depth = np.where(on, zc_top, h)
    hand = on & (z < occlude_below_z)
    depth = np.where(hand, zc_top - 0.02, depth)     # the hand lies on top of that part
    seen = on & ~hand
    pts = np.stack([x[seen], np.full(seen.sum(), top), z[seen]], 1)
    view = geometry.View(depth, K, np.linalg.inv(world_from_cam))
    return pts, view


def test_free_space_stops_a_partial_face_sliding(phone):
    """The visible part of a face fits anywhere on the model's face: only the free space beside
    the observed edge (the sensor sees the table there) says where the model ends."""
    pts, view = _top_view(phone)
    P, N = phone.posed({"hinge": 0.0})
    slid = np.linalg.inv(_pose([0, 0, 0], [0.0, 0.0, 0.015]))          # object_from_world, 15 mm off
    T, _, _ = geometry.icp(pts[::4], P, N, slid, iterations=30, trim=1.0, min_eig=0.02)
    assert abs(np.linalg.inv(T)[2, 3]) > 0.01                           # nothing in the scan stops it
    T, _, _ = geometry.icp(pts[::4], P, N, slid, iterations=30, trim=1.0, min_eig=0.02, view=view)
    E = np.linalg.inv(T)
    assert np.linalg.norm(E[:3, 3]) < 0.003        # the free-space test ignores a 2-pixel (2 mm) margin
    assert geometry.free_space(view, P, N, E) < 0.01 < geometry.free_space(view, P, N, np.linalg.inv(slid))


def test_floor_keeps_the_model_above_the_table():
    """Only the cup's outer wall is seen: nothing in the scan fixes its height, the table does."""
    cup = geometry.declared_object("cup", n_points=4000)
    P, N = cup.rigid_pts, cup.rigid_nrm
    r = np.linalg.norm(P[:, [0, 2]], axis=1)
    wall = (np.abs(r - 0.040) < 0.0005) & (np.abs(N[:, 1]) < 0.1) & (P[:, 1] > 0.01) & (P[:, 1] < 0.09)
    src = P[wall]
    sunk = np.linalg.inv(_pose([0, 0, 0], [0.0, -0.004, 0.0]))
    T, _, _ = geometry.icp(src, P, N, sunk, iterations=20, trim=1.0, min_eig=0.02)
    assert np.linalg.inv(T)[1, 3] < -0.0035
    T, _, _ = geometry.icp(src, P, N, sunk, iterations=20, trim=1.0, min_eig=0.02,
                           floor=(np.array([0.0, 1.0, 0.0]), 0.0))
    E = np.linalg.inv(T)
    assert abs(E[1, 3]) < 0.001 and np.linalg.norm(E[[0, 2], 3]) < 0.001


def test_near_symmetries_of_the_declared_objects(phone):
    """The closed phone's halves and ends swap (3 half-turns); the camera's lens and the cup's
    handle break every half-turn; a surface of revolution keeps the one about its axis."""
    P, _ = phone.posed({"hinge": 0.0})
    assert len(geometry.self_symmetries(P)) == 3
    P, _ = phone.posed({"hinge": 1.5})                 # open: no symmetry left
    assert geometry.self_symmetries(P) == []
    cam = geometry.declared_object("camera", n_points=3000)
    assert geometry.self_symmetries(cam.posed({"lens": 0.0})[0]) == []
    cup = geometry.declared_object("cup", n_points=3000)
    assert geometry.self_symmetries(cup.rigid_pts) == []
    pestle = geometry.declared_object("pestle", n_points=3000)
    S = geometry.self_symmetries(pestle.rigid_pts)
    assert len(S) == 1 and np.allclose(S[0][:3, 1], [0, 1, 0])


def test_an_object_not_held_rests_on_the_table():
    """Wall-only view again: an object the hand does not hold cannot float above the table."""
    cup = geometry.declared_object("cup", n_points=4000)
    grid = geometry.ModelGrid(cup)
    P, N = cup.rigid_pts, cup.rigid_nrm
    r = np.linalg.norm(P[:, [0, 2]], axis=1)
    src = P[(np.abs(r - 0.040) < 0.0005) & (np.abs(N[:, 1]) < 0.1) & (P[:, 1] > 0.01) & (P[:, 1] < 0.09)]
    floating = np.linalg.inv(_pose([0, 0, 0], [0.0, 0.006, 0.0]))
    floor = (np.array([0.0, 1.0, 0.0]), 0.0)
    T, _, _, _ = geometry.track_icp(src, grid, floating, 0.0, iterations=15, trim=1.0, min_eig=0.02, floor=floor)
    assert np.linalg.inv(T)[1, 3] > 0.005                     # held: nothing says where it is
    T, _, _, _ = geometry.track_icp(src, grid, floating, 0.0, iterations=15, trim=1.0, min_eig=0.02, floor=floor,
                                    rest=True)
    assert abs(np.linalg.inv(T)[1, 3]) < 0.001
