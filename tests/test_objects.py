"""Bundled objects (issue 3): watertight parts, named nodes, articulation declarations, determinism."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import hoconv
from hoconv_plugins.objects import OBJECT_IDS, get_object
from hoconv_plugins.objects.build import DEFAULT_OUT, build
from hoconv_plugins.objects.objects import KEY_NODE

from golden import assert_rebuilt


@pytest.mark.parametrize("oid", OBJECT_IDS)
def test_parts_are_watertight(oid):
    for name, mesh in get_object(oid).meshes():
        assert mesh.is_watertight and mesh.is_winding_consistent, name
        assert mesh.volume > 0, name


def test_sizes_are_plausible():
    phone = get_object("phone")
    w = phone.part_world(np.eye(4), {"hinge": 0.0})
    pts = np.vstack([m.vertices @ w[n][:3, :3].T + w[n][:3, 3] for n, m in phone.meshes()])
    ext = pts.max(0) - pts.min(0)
    assert np.allclose(sorted(ext), [0.0167, 0.045, 0.090], atol=0.002)


def test_built_assets_have_named_nodes_and_tags(tmp_path):
    files = build(tmp_path)
    for oid in OBJECT_IDS:
        glb = tmp_path / f"{oid}.glb"
        asset = hoconv.read(glb)
        names = asset.node_names()
        tagged = dict(asset.tagged_objects())
        assert oid in tagged and tagged[oid]["object"] == oid
        desc = json.loads((tmp_path / f"{oid}.json").read_text())
        for a in desc["articulations"]:
            assert a["node"] in names and a["type"] in ("revolute", "prismatic")
            assert a["range"][0] <= min(a["states"].values()) <= max(a["states"].values()) <= a["range"][1]
        assert desc["states"] == list(get_object(oid).states)
    names = hoconv.read(tmp_path / "phone.glb").node_names()
    assert all(KEY_NODE[k] in names for k in "0123456789*#")
    assert {"phone_body", "phone_display"} <= set(names)
    assert {"camera_body", "camera_button", "camera_lens"} <= set(hoconv.read(tmp_path / "camera.glb").node_names())
    assert "mortar" in hoconv.read(tmp_path / "pestle.glb").node_names()
    # deterministic, and the committed examples are up to date
    for f in files:
        assert_rebuilt(f, DEFAULT_OUT / f.name)
