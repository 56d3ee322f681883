"""Right <-> left hand by the reflection x -> -x (hoconv/hand.py: the left hand is the mirrored
right hand)."""
from __future__ import annotations

import re

import numpy as np

from hoconv import so3
from hoconv.hand import Dof, HandRig

_M = np.array([-1.0, 1.0, 1.0])
_SWAP = {"right": "left", "left": "right", "Right": "Left", "Left": "Right", "RIGHT": "LEFT", "LEFT": "RIGHT"}


def _swap_words(text: str) -> str:
    return re.sub(r"\b(right|left|Right|Left|RIGHT|LEFT)\b", lambda m: _SWAP[m.group(1)], text)


def mirror_name(name: str) -> str:
    """``adult_right`` <-> ``adult_left``; other names get no suffix change."""
    for a, b in (("_right", "_left"), ("_left", "_right")):
        if name.endswith(a):
            return name[: -len(a)] + b
    return name


def mirror_axis(axis) -> tuple[float, float, float]:
    """Axis of the mirrored rotation: a rotation by t about ``a`` becomes one by t about -M a."""
    a = -np.asarray(axis, dtype=np.float64) * _M
    return tuple(float(x) + 0.0 for x in a)  # + 0.0: no negative zeros


def mirror_rig(rig: HandRig) -> HandRig:
    """The other hand: translations, vertices and tip normals mirrored, rotations conjugated by
    the reflection (``+ 0.0`` keeps negative zeros out of the files), face winding flipped (so
    normals still point out), DOF axes mirrored so the same angles give the mirrored pose; name
    suffix ``_right``/``_left`` and side swapped."""
    side = "left" if rig.side == "right" else "right"
    dofs = tuple(Dof(d.joint, d.kind, mirror_axis(d.axis), d.lower, d.upper) for d in rig.dofs)
    meta = dict(rig.meta)
    meta["mirrored_from"] = rig.name
    return HandRig(
        name=mirror_name(rig.name), side=side,
        rest_translations=np.asarray(rig.rest_translations) * _M + 0.0,
        rest_rotations=so3.mirror_x(rig.rest_rotations) + 0.0,
        dofs=dofs,
        vertices=np.asarray(rig.vertices) * _M + 0.0,
        faces=np.asarray(rig.faces)[:, [0, 2, 1]],
        skin_joints=rig.skin_joints, skin_weights=rig.skin_weights,
        tip_normals=np.asarray(rig.tip_normals) * _M + 0.0,
        description=_swap_words(rig.description), file="", meta=meta,
    )
