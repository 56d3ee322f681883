import numpy as np
from scipy.spatial.transform import Rotation

from hoconv import so3


def test_multiply_matches_scipy():
    rng = np.random.default_rng(0)
    a = Rotation.random(50, random_state=1).as_quat()
    b = Rotation.random(50, random_state=2).as_quat()
    ours = so3.multiply(a, b)
    ref = (Rotation.from_quat(a) * Rotation.from_quat(b)).as_quat()
    assert np.allclose(np.abs(np.sum(ours * ref, axis=1)), 1.0, atol=1e-12)
    v = rng.normal(size=(50, 3))
    assert np.allclose(so3.rotate(a, v), Rotation.from_quat(a).apply(v), atol=1e-12)


def test_slerp_endpoints_midpoint_and_short_arc():
    a = so3.from_axis_angle([0, 0, 1], 0.0)
    b = so3.from_axis_angle([0, 0, 1], np.pi / 2)
    assert np.allclose(so3.slerp(a, b, 0.0), a)
    assert np.allclose(so3.slerp(a, b, 1.0), b)
    mid = so3.slerp(a, b, 0.5)
    assert np.isclose(so3.angle_between(mid, so3.from_axis_angle([0, 0, 1], np.pi / 4)), 0.0, atol=1e-9)
    # -b is the same rotation: slerp must take the short way
    assert np.isclose(so3.angle_between(so3.slerp(a, -b, 0.5), mid), 0.0, atol=1e-9)


def test_continuous_removes_sign_flips():
    q = so3.from_axis_angle([1, 0, 0], np.linspace(0, 2 * np.pi, 40))
    q[::3] *= -1
    c = so3.continuous(q)
    assert np.all(np.sum(c[1:] * c[:-1], axis=1) >= 0)
    assert np.allclose(np.abs(np.sum(c * q, axis=1)), 1.0)


def test_matrix_roundtrip_and_compose_decompose():
    q = Rotation.random(20, random_state=3).as_quat()
    m = so3.to_matrix(q)
    assert np.allclose(np.abs(np.sum(so3.from_matrix(m) * q, axis=1)), 1.0)
    t = np.arange(60.0).reshape(20, 3)
    s = np.full((20, 3), 2.0)
    M = so3.compose(t, q, s)
    t2, q2, s2 = so3.decompose(M)
    assert np.allclose(t2, t) and np.allclose(s2, s)
    assert np.allclose(np.abs(np.sum(q2 * q, axis=1)), 1.0)


def test_mirror_x_is_reflection_conjugation():
    M = np.diag([-1.0, 1.0, 1.0])
    q = Rotation.random(10, random_state=4).as_quat()
    ref = M @ so3.to_matrix(q) @ M
    assert np.allclose(so3.to_matrix(so3.mirror_x(q)), ref)


def test_wxyz_order():
    q = np.array([0.1, 0.2, 0.3, 0.9])
    assert np.allclose(so3.xyzw_to_wxyz(q), [0.9, 0.1, 0.2, 0.3])
    assert np.allclose(so3.wxyz_to_xyzw(so3.xyzw_to_wxyz(q)), q)


def test_axis_angle_roundtrip():
    axis, angle = so3.to_axis_angle(so3.from_axis_angle([0, 1, 0], 1.25))
    assert np.allclose(axis, [0, 1, 0]) and np.isclose(angle, 1.25)


def test_rotvec_left_jacobian_is_the_derivative_of_the_exponential_map():
    # d exp([r]x) / d r_i == [J e_i]x exp([r]x), by central differences, near 0 (the series)
    # and far from it
    for r in ([0.3, -1.2, 2.0], [1e-6, 2e-6, 0.0], [0.0, 0.0, 0.0], [3.0, 0.1, 0.1]):
        r = np.array(r)
        J = so3.rotvec_left_jacobian(r)
        R0 = Rotation.from_rotvec(r).as_matrix()
        for i in range(3):
            d = np.zeros(3)
            d[i] = 1e-6
            dR = (Rotation.from_rotvec(r + d).as_matrix() - Rotation.from_rotvec(r - d).as_matrix()) / 2e-6
            assert np.allclose(dR, so3.hat(J[:, i]) @ R0, atol=1e-8)
    assert np.array_equal(so3.hat([1.0, 2.0, 3.0]) @ np.array([4.0, 5.0, 6.0]), np.cross([1, 2, 3], [4, 5, 6]))
