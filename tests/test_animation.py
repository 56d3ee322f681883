"""Sampling object animations: the object track of synthesis depends on it."""
import numpy as np
import pytest

import hoconv
from builders import animated_cube


def _x(path, times):
    asset = hoconv.read(path)
    return asset.sample_world(["cube"], times)[0, :, 0, 3]


def test_linear(tmp_path):
    p = tmp_path / "a.glb"
    animated_cube(p)
    assert np.allclose(_x(p, [-1, 0, 0.5, 1, 1.5, 2, 9]), [0, 0, 0.5, 1, 0.75, 0.5, 0.5])


def test_step(tmp_path):
    p = tmp_path / "a.glb"
    animated_cube(p, interpolation="STEP")
    assert np.allclose(_x(p, [0, 0.5, 0.999, 1, 1.5, 2]), [0, 0, 0, 1, 1, 0.5])


def test_cubicspline_zero_tangents_is_smoothstep(tmp_path):
    p = tmp_path / "a.glb"
    animated_cube(p, interpolation="CUBICSPLINE")
    u = 0.25
    smooth = 3 * u**2 - 2 * u**3
    assert np.allclose(_x(p, [0, 0.25, 1, 2]), [0, smooth, 1, 0.5])


def test_time_range_and_names(tmp_path):
    p = tmp_path / "a.gltf"
    animated_cube(p, times=(0.5, 1.0, 3.25))
    a = hoconv.read(p)
    assert a.time_range() == (0.5, 3.25)
    assert a.animation_names() == ["move"]
    assert a.tagged_objects() == [("cube", {"object": "cube"})]
    with pytest.raises(hoconv.InputError, match="no animation named 'nope'"):
        a.time_range("nope")
    with pytest.raises(hoconv.InputError, match="no node named 'ghost'"):
        a.sample_world(["ghost"], [0.0])


def test_parent_chain_and_rotation(tmp_path):
    from builders import rich_asset
    p = rich_asset(tmp_path)
    a = hoconv.read(p)
    w = a.sample_world(["tip_joint"], [0.0, 0.5])[0]
    # tip at y=1 under root; at t=0.5 rotated 45 deg about z, but its own origin is unchanged
    assert np.allclose(w[:, :3, 3], [[0, 1, 0], [0, 1, 0]], atol=1e-6)
    assert np.allclose(w[1, :3, 0], [np.cos(np.pi / 4), np.sin(np.pi / 4), 0], atol=1e-6)
